"""The simulated lab that stands in for the thesis's hardware (LAB.md).

``scene`` builds the MJCF from the shared Gen3 tables, ``lab`` holds the physics and the
sensors, ``receiver`` the seeded subjects and their actions, ``trial`` plays an act out.
"""

import os

# Rendering is off-screen on the CPU unless the user chose another backend.
os.environ.setdefault("MUJOCO_GL", "egl")
