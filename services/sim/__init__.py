"""The simulator service (``ibvs sim``): MuJoCo quadrotor with hector-like velocity control, a
rendered downward camera and AprilTags on the ground. Placeholder docstring: see below."""

import os

# MuJoCo picks its GL backend at import: offscreen EGL unless the user chose otherwise.
os.environ.setdefault("MUJOCO_GL", "egl")
