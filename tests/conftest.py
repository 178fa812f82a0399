import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; dm_control warns without it
