"""The device-resident path names its device wherever it makes a tensor.

Its tests run it on Warp's CPU device, where a tensor made without ``device=`` lands on the
right device by chance: on a GPU the same line would put it on the CPU and fail, or copy,
at the first mix. So every torch factory call in the device-resident modules must say where
its tensor goes (issue #36: nothing of this path has yet run on a GPU)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEVICE_MODULES = ("swarm_mj/device_env.py", "swarm_mj/device_tasks.py")
FACTORIES = {
    "arange", "as_tensor", "empty", "eye", "full", "linspace", "ones", "rand", "randint",
    "randn", "randperm", "tensor", "zeros",
}  # fmt: skip
"""torch functions that make a tensor from nothing (or from host data) on a device they are
told, else the CPU; ``*_like`` and methods of a tensor follow their tensor."""


def factory_calls_without_device(source: str) -> list[tuple[int, str]]:
    """``(line, name)`` of each ``torch.<factory>(...)`` call that passes no ``device=``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
            continue
        func = node.func
        if not (isinstance(func.value, ast.Name) and func.value.id == "torch"):
            continue
        if func.attr in FACTORIES and not any(k.arg == "device" for k in node.keywords):
            found.append((node.lineno, func.attr))
    return found


@pytest.mark.parametrize("module", DEVICE_MODULES)
def test_every_tensor_the_device_path_makes_names_its_device(module):
    missing = factory_calls_without_device((ROOT / module).read_text())
    assert not missing, f"{module}: torch factories without device= at (line, name) {missing}"


def test_the_check_finds_a_factory_call_without_a_device():
    source = (
        "import torch\na = torch.zeros(3, device=d)\nb = torch.rand((2, 2))\nc = x.new_zeros(3)\n"
    )
    assert factory_calls_without_device(source) == [(3, "rand")]
