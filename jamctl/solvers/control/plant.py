"""The plant: the system under control, simulated by jamctl's IDAS simulator (homogeneous or
layered, its own parameters), stepped one sample at a time with the applied traction, and
measured with seeded noise."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from jamctl.discretise.reduction import Choice, build_setup
from jamctl.io.control_settings import PlantSettings
from jamctl.io.scene import Scene
from jamctl.solvers.simulate import Simulator, Stepper


class Plant:
    """One plant: ``apply`` a traction ramp (levels in units of the *controller's* tau_cr^s,
    direction ``s``), read its true state (``truth``) and its noisy measurements
    (``measure``). It starts in the steady shear at ``pre_level`` of its own tau_cr^s in
    direction ``-s`` (its steady orientation does not depend on the level)."""

    def __init__(self, scene: Scene, plant: PlantSettings, tau_s_model: float, s: float,
                 pre_level: float, output_dt: float):  # fmt: skip
        self.settings = plant
        pscene = replace(
            scene,
            parameters=plant.parameters,
            initial=plant.initial,
            solver=replace(scene.solver, reltol=plant.reltol, abstol=plant.reltol * 1e-2,
                           output_dt=output_dt, jam_margin=max(scene.solver.jam_margin,
                                                               10 * plant.reltol)),
        )  # fmt: skip
        choice = Choice(model=plant.model, orientation="planar", reason="the plant")
        self.setup = build_setup(pscene, choice, -s * pre_level)
        self.sim = Simulator(self.setup)
        self.stepper = Stepper(self.sim, -s * pre_level)
        self.s = s
        #: levels of the controller's units -> the plant's (tau_b / tau_cr^s of the plant)
        self.scale = tau_s_model / self.setup.tau_scale
        self.rng = np.random.default_rng(plant.seed)

    def apply(self, t1: float, level0: float, level1: float) -> None:
        """The traction linear from ``level0`` to ``level1`` (controller's units, direction
        ``s``) until ``t1``."""
        self.stepper.ramp(t1, self.s * level0 * self.scale, self.s * level1 * self.scale)

    def truth(self) -> dict:
        """The true state now: the layer-mean orientation (planar vector) and A_p, the strain,
        the overall shear rate, whether a cell is jammed."""
        x = self.stepper.x
        a = x[:-1].reshape(self.setup.cells, 3)
        return {
            "a": a.mean(axis=0),
            "A_p": float(np.mean(a[:, 0] + a[:, 1])),
            "gamma": float(self.s * x[-1]),
            "rate": self.stepper.rate,
            "jammed": self.stepper.jammed,
        }

    def measure(self, what: tuple[str, ...], truth: dict | None = None) -> np.ndarray:
        """The measured quantities (``"rate"``, ``"strain"``), each with relative Gaussian noise
        of sd ``noise`` (seeded)."""
        tr = truth or self.truth()
        y = np.array([tr["rate"] if m == "rate" else tr["gamma"] for m in what])
        return y * (1.0 + self.settings.noise * self.rng.standard_normal(len(y)))
