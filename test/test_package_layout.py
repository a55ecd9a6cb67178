"""The install layouts users rely on.

* ``colcon build`` of a clean copy of the package puts every declared console script into
  ``lib/rocket_ads`` of the install, where ``ros2 run`` looks for it (through
  ``ament_index_python``).
* ``pip install`` puts the ``rocket-ads`` command on PATH (``<prefix>/bin``).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _tracked_sources(dest: Path) -> None:
    """Copy the files git tracks (a clean checkout) plus untracked, non-ignored ones."""
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, check=True, capture_output=True, text=True,
    ).stdout.split()  # fmt: skip
    for rel in out:
        src = REPO / rel
        if not src.is_file():
            continue
        dst = dest / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)


def _declared_console_scripts() -> list[str]:
    """The console-script names of setup.py's ``CONSOLE_SCRIPTS`` list (read as text:
    importing setup.py would run ``setup()``)."""
    text = (REPO / "setup.py").read_text()
    start = text.index("CONSOLE_SCRIPTS = [")
    block = text[start : text.index("]", start)]
    names = [
        line.split("=")[0].strip().strip('"') for line in block.splitlines()[1:] if "=" in line
    ]
    assert names, "setup.py declares no console scripts"
    return names


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("AMENT_PREFIX_PATH", None)
    return env


@pytest.mark.skipif(shutil.which("colcon", path=str(BIN)) is None, reason="colcon not installed")
def test_colcon_install_layout(tmp_path: Path) -> None:
    ws = tmp_path / "ws"
    _tracked_sources(ws / "src" / "rocket_ads")
    env = _env()
    proc = subprocess.run(
        [str(BIN / "colcon"), "--log-base", str(tmp_path / "log"), "build",
         "--base-paths", "src", "--build-base", "build", "--install-base", "install",
         "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-4000:]

    prefix = ws / "install" / "rocket_ads"
    scripts = _declared_console_scripts()
    for name in scripts:
        exe = prefix / "lib" / "rocket_ads" / name
        assert exe.is_file(), f"console script {name} missing from {exe.parent}"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"

    # What `ros2 run rocket_ads <exe>` does: resolve the package prefix via the ament index.
    env["AMENT_PREFIX_PATH"] = str(prefix)
    code = (
        "from ament_index_python.packages import get_package_prefix, get_package_share_directory\n"
        "import os, sys\n"
        "p = get_package_prefix('rocket_ads')\n"
        "print(p)\n"
        "print(get_package_share_directory('rocket_ads'))\n"
        "for n in sys.argv[1:]:\n"
        "    assert os.access(os.path.join(p, 'lib', 'rocket_ads', n), os.X_OK), n\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, *scripts], env=env, capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stderr
    lines = res.stdout.split()
    assert Path(lines[0]) == prefix
    share = Path(lines[1])
    assert (share / "package.xml").is_file()
    for name in ("rich", "imef", "caper"):
        assert (share / "config" / "scenarios" / f"{name}.yaml").is_file()

    # The installed command runs from the install space (not the source tree).
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env["PYTHONPATH"] = str(site)
    run = subprocess.run(
        [str(prefix / "lib" / "rocket_ads" / "rocket-ads"), "--help"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode == 0, run.stderr
    assert "simulate" in run.stdout


def test_pip_install_puts_command_on_path(tmp_path: Path) -> None:
    src = tmp_path / "src"
    _tracked_sources(src)
    # --target installs beside (not over) the environment's own copy of the package.
    prefix = tmp_path / "target"
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
         "--use-pep517", "--target", str(prefix), "-q", str(src)],
        env=_env(), capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    exe = prefix / "bin" / "rocket-ads"
    assert exe.is_file(), sorted(p.name for p in (prefix / "bin").iterdir())
    assert not (prefix / "lib" / "rocket_ads").exists(), "pip must not hide it in lib/rocket_ads"
    assert (prefix / "share" / "rocket_ads" / "config" / "scenarios" / "imef.yaml").is_file()
