"""The Letter's model, written once in CasADi: Eqs. (1)-(7) (:mod:`.equations`) and the
rate-independent strain-space form of Eq. (2) for homogeneous shear (:mod:`.strain`)."""
