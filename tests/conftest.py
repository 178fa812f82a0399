import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; dm_control warns without it

from hypothesis import settings  # noqa: E402

# CI replays the same examples every run (a property found false there is reproducible);
# local runs keep exploring new ones.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
