"""The Unitree A1 on the paper's 80 heightfield worlds: ``env`` (A1Env, reset/step under PMTG),
``terrain`` (the 4 x 20 grid of slopes, stairs, uneven ground and beams), ``kinematics``
(analytic leg IK/FK). Its MJCF (``a1.xml`` from ``make_a1.py``, ``scene.xml``) and facts live in
``models/a1/`` at the top level (``env.MODELS_DIR``)."""
