"""Offline analyses that write files (figures, tables) from the pure model."""
