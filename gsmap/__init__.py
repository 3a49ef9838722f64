"""gsmap: Gaussian Splatting maps and monocular relocalization for driving scenes."""

__version__ = "0.1.0"
