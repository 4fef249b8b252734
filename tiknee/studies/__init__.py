"""Studies beyond the main job, each a registered scenario (:mod:`tiknee.registry`): passive
flexion, mesh sensitivity, rigid against deformable bones, the tolerance effect."""
