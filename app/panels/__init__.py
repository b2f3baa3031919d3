"""The studio's dock panels: one file per panel, each a thin widget over core/ models."""
