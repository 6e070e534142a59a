"""yoho: point-cloud registration with rotation-equivariant descriptors (You Only Hypothesize Once)."""

__version__ = "0.1.0"
