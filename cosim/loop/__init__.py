"""The loop: the fixed-step master, the backends that step the plant, its signals, one run, the loop as SSP."""
