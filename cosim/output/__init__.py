"""What a run writes: its folder (published whole or not at all), the paper's figures, and files written whole."""
