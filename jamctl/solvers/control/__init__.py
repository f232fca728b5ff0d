"""Closed-loop traction control: a nonlinear model-predictive controller (:mod:`.controller`)
that re-plans the traction at every sample from a moving-horizon estimate of the hidden
orientation (:mod:`.estimator`), on the controller's homogeneous model (:mod:`.model`), driving
a simulated plant (:mod:`.plant`) whose parameters or structure may differ.

The pipeline, one module each: :mod:`.setting` (the scene read, the open-loop designs),
:mod:`.loop` (the closed loop and the open-loop comparison), :mod:`.job` (files, plants),
:mod:`.codegen` (generated C)."""
