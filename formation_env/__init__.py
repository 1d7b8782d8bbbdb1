"""formation_env: multi-robot formation environments driven by the scalar-field formation law."""

__version__ = "0.1.0"

__all__ = ["__version__"]
