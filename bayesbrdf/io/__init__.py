"""Data sources: MERL ``.binary`` files, neural reconstructions and synthetic materials."""
