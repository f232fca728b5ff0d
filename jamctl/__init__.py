"""jamctl: strain hardening, jamming and unjamming of axisymmetric grains (CasADi).

The public API (imported lazily, so ``import jamctl`` is cheap)::

    scene = jamctl.load_scene("problems/fig4_double_reversal.toml", rg=0.5, accuracy="fast")
    result = jamctl.simulate(scene)          # SimulationResult; result["1.1"] a CaseResult
    crit = jamctl.critical_shear(rg=0.6, levels=(1.1, 1.13))
    jamctl.phase_diagram(...), jamctl.design_protocol(scene), jamctl.export(scene, "out/x")
    jamctl.calibrate("problems/letter_fit.toml")  # fit Eq. (5) constants to data
    jamctl.control("control_mismatch")  # NMPC + MHE on a plant unlike the model
    jamctl.load_result("out/fig4")
"""

__version__ = "0.3.0"

from jamctl import teardown as _teardown

_teardown.register()  # caches are kept, not freed, at exit (jamctl/teardown.py)

_API = {
    "load_scene": "jamctl.api",
    "simulate": "jamctl.api",
    "run_scene": "jamctl.api",
    "on_progress": "jamctl.io.progress",
    "show_progress": "jamctl.io.progress",
    "critical_shear": "jamctl.api",
    "phase_diagram": "jamctl.api",
    "design_protocol": "jamctl.api",
    "calibrate": "jamctl.api",
    "control": "jamctl.api",
    "SHAPE_KEYS": "jamctl.api",
    "export": "jamctl.api",
    "CriticalShear": "jamctl.results",
    "CalibrationResult": "jamctl.results",
    "JobResult": "jamctl.results",
    "PhaseDiagram": "jamctl.results",
    "ExportResult": "jamctl.results",
    "WorkPrecisionResult": "jamctl.results",
    "ProtocolDesign": "jamctl.results",
    "ControlResult": "jamctl.results",
    "work_precision": "jamctl.bench.workprecision",
    "LETTER": "jamctl.api",
    "load_result": "jamctl.results",
    "SimulationResult": "jamctl.results",
    "CaseResult": "jamctl.results",
    "Scene": "jamctl.io.scene",
    "JamctlError": "jamctl.errors",
    "InputError": "jamctl.errors",
    "SceneError": "jamctl.errors",
    "SolverError": "jamctl.errors",
    "NotFoundError": "jamctl.errors",
}
__all__ = sorted(_API)


def __getattr__(name: str):
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'jamctl' has no attribute {name!r}")


def __dir__():
    return sorted(["__version__", *__all__])
