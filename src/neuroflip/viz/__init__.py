"""Figures: surface renders, curves, TensorBoard figure logging."""
