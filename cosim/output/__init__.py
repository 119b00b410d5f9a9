"""What a run writes: its folder (published whole or not at all), the paper's figures, files written whole."""
