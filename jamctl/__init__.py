"""jamctl: strain hardening, jamming and unjamming of axisymmetric grains (CasADi)."""

__version__ = "0.1.0"
