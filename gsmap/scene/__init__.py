"""Gaussian scene graph (paper §3.1, OmniRe-style): background, rigid,
deformable, SMPL and sky nodes, composed and rendered at time t."""
