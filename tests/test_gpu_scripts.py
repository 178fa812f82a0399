"""The GPU machine's packages (issue #36): ``scripts/gpu_wheelhouse.sh`` packs a site folder
into parts, ``scripts/gpu_site.sh`` (sourced by ``gpu_check.sh``) checks and unpacks them.
Offline: a small site folder of our own stands in for the downloaded packages (``SITE``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYVER = f"{sys.version_info[0]}.{sys.version_info[1]}"


def _pack(tmp_path: Path, parts: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "scripts/gpu_wheelhouse.sh"],
        cwd=ROOT,
        env={**os.environ, "GPU_PARTS": str(parts), "PYVER": PYVER, "XZ_LEVEL": "-0", **env},
        capture_output=True,
        text=True,
    )


def _use(parts: Path, site: Path) -> subprocess.CompletedProcess:
    """gpu_check.sh's first step, then an import from the unpacked folder."""
    script = (
        'source scripts/gpu_site.sh && gpu_site && "$PYTHON" -c "import fakepkg; '
        'print(fakepkg.VALUE)"'
    )
    env = {**os.environ, "GPU_PARTS": str(parts), "GPU_SITE": str(site), "PYTHON": sys.executable}
    return subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True)


@pytest.fixture
def packed(tmp_path):
    """Three parts of a site folder holding ``fakepkg`` (3 MB that xz cannot shrink)."""
    site = tmp_path / "fake-site"
    (site / "fakepkg").mkdir(parents=True)
    (site / "fakepkg" / "__init__.py").write_text("VALUE = 42\n")
    (site / "fakepkg" / "blob.bin").write_bytes(os.urandom(3 * 2**20 - 4096))
    parts = tmp_path / "parts"
    done = _pack(tmp_path, parts, SITE=str(site), PART_MB="1")
    assert done.returncode == 0, done.stderr
    return parts


def test_the_parts_join_into_a_site_on_the_path(packed, tmp_path):
    assert sorted(p.name for p in packed.iterdir()) == ["1", "2", "3"]
    manifest = (packed / "1" / "MANIFEST").read_text().splitlines()
    assert manifest[:2] == [f"python {PYVER}", "parts 3"] and len(manifest) == 5
    used = _use(packed, tmp_path / "site")
    assert used.returncode == 0, used.stdout + used.stderr
    assert used.stdout.splitlines()[-1] == "42"


def test_a_missing_or_damaged_part_is_one_line_naming_the_fix(packed, tmp_path):
    part = next((packed / "2").iterdir())
    data = part.read_bytes()
    part.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    damaged = _use(packed, tmp_path / "site")
    assert damaged.returncode == 2 and "copy them all again" in damaged.stdout
    part.unlink()
    missing = _use(packed, tmp_path / "site")
    assert missing.returncode == 2
    assert "holds 2 of the 3 parts" in missing.stdout and not (tmp_path / "site").exists()


def test_parts_for_another_python_are_refused_with_the_command_that_fixes_it(packed, tmp_path):
    manifest = packed / "1" / "MANIFEST"
    manifest.write_text(manifest.read_text().replace(f"python {PYVER}", "python 3.9", 1))
    refused = _use(packed, tmp_path / "site")
    assert refused.returncode == 2
    assert f"pack it again with PYVER={PYVER} bash scripts/gpu_wheelhouse.sh" in refused.stdout


def test_the_packer_leaves_a_folder_of_other_files_alone(tmp_path):
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    refused = _pack(tmp_path, other, SITE=str(tmp_path))
    assert refused.returncode == 2 and "GPU_PARTS" in refused.stderr
    assert (other / "notes.txt").read_text() == "keep me"


def test_without_parts_nothing_happens(tmp_path):
    script = "source scripts/gpu_site.sh && gpu_site && echo ok"
    env = {**os.environ, "GPU_PARTS": str(tmp_path / "none"), "PYTHON": sys.executable}
    done = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout == "ok\n"
