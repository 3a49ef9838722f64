"""Relocalization: PnP, 2D-3D lifting, the render-and-refine loop, evaluation."""
