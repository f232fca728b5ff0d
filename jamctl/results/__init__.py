"""The result objects of the public API, one family: typed, with arrays, ``.plot()``,
``.save(dir)`` and ``.to_dict()``.

- :mod:`.simulation`: :class:`SimulationResult` and its :class:`CaseResult` per case, and
  :func:`load_result`, which reads any saved result back;
- :mod:`.jobs`: :class:`CriticalShear` (strain space) and the :class:`JobResult` of every job
  whose native output is a set of files: :class:`PhaseDiagram`, :class:`CalibrationResult`,
  :class:`ProtocolDesign`, :class:`ControlResult`, :class:`ExportResult`,
  :class:`WorkPrecisionResult`.

The jobs' classes are loaded when first used, so a simulation does not define them.
"""

from __future__ import annotations

from jamctl.results.simulation import CaseResult, SimulationResult, load_result

#: The classes of :mod:`.jobs`, loaded on first use.
JOB_RESULTS = (
    "CriticalShear",
    "CalibrationResult",
    "ControlResult",
    "JobResult",
    "ExportResult",
    "WorkPrecisionResult",
    "PhaseDiagram",
    "ProtocolDesign",
)

#: What a saved job directory is read back as (:func:`load_result`), by the job its marker
#: names: the result class and the JSON file that is its ``data``.
SAVED_JOBS = {
    "phase_diagram": ("PhaseDiagram", "phase_diagram.json"),
    "calibrate": ("CalibrationResult", "calibration.json"),
    "protocol": ("ProtocolDesign", "protocol.json"),
    "control": ("ControlResult", "control.json"),
    "export": ("ExportResult", "manifest.json"),
    "critical": ("JobResult", "summary.json"),
    # the work-precision study; any other benchmark is read as a JobResult of its one JSON file
    "bench": ("WorkPrecisionResult", "summary.json"),
}

__all__ = ["CaseResult", "SimulationResult", "load_result", *JOB_RESULTS]


def __getattr__(name: str):
    if name in JOB_RESULTS:
        from jamctl.results import jobs

        return getattr(jobs, name)
    raise AttributeError(f"module 'jamctl.results' has no attribute {name!r}")
