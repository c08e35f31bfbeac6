"""One module per system: each composes the stages into a per-frame ``process``."""
