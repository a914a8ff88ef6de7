"""PanoVine: firmware bridge, host tools, simulator and visuomotor policy for soft growing vine robots."""

__version__ = "0.1.0"
