"""The loop: the fixed-step master, the backends that step the plant, the signals it precomputes, one run end to end, and the loop as an SSP system."""
