"""From a scene to the equations it needs: the least exact reduction (:mod:`.reduction`), the
numeric set-up of a run (:mod:`.setup`) and the finite-volume layer DAE (:mod:`.layer`)."""
