"""Plain SciPy scripts of the same physics that a user would write, run as separate processes by
``jamctl bench startup`` for whole-process timing. They import only NumPy, SciPy and jamctl's
NumPy reference of the equations (:mod:`jamctl.bench.baselines`, no CasADi)."""
