"""jaxpush: learned models, adaptive QP control, simulation and planning for magnetic
micro-robots that push objects without contact (Jia et al., paper in shared/seeds)."""

__version__ = "0.1.0"
