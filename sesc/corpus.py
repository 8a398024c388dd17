"""A corpus of real URDFs nobody here wrote: example-robot-data's wheel and pybullet_data.

Used by the corpus test (tests/test_sesc_corpus.py), the benchmark (TALOS) and anyone trying
`hil sesc` on a real robot. The example-robot-data wheel (131 MB) is fetched once with
`pip download --no-deps` at a pinned version, checked against its pinned SHA-256, and only its
`*.urdf` files (3 MB) are kept, under ``$XDG_CACHE_HOME/hoap3-hil/corpus`` (default
``~/.cache/hoap3-hil/corpus``; ``HOAP3_HIL_CORPUS`` overrides the folder). Stdlib only.

    robots = sesc.corpus.example_robot_data()          # Path of .../robots, fetched if absent
    talos = robots / "talos_data/robots/talos_reduced.urdf"
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ERD_VERSION = "6.0.0"
ERD_WHEEL = f"example_robot_data-{ERD_VERSION}-0-py3-none-any.whl"
ERD_SHA256 = "424092a8093411ac2cd4ccc0572382bfc6b5eb4833aa984ef5e671dd67cd0a6e"
_PREFIX = "cmeel.prefix/share/example-robot-data/robots/"

#: Humanoids of the corpus with a sole/foot link to root the SESC at (relative to robots/).
HUMANOID_FEET = {
    "talos_data/robots/talos_reduced.urdf": ("left_sole_link", "right_sole_link"),
    "talos_data/robots/talos_full_v2.urdf": ("left_sole_link", "right_sole_link"),
    "icub_description/robots/icub.urdf": ("l_sole", "r_sole"),
    "icub_description/robots/icub_reduced.urdf": ("l_sole", "r_sole"),
    "romeo_description/urdf/romeo.urdf": ("l_sole", "r_sole"),
    "romeo_description/urdf/romeo_small.urdf": ("l_sole", "r_sole"),
    "g1_description/urdf/g1_29dof_rev_1_0.urdf": ("left_ankle_roll_link", "right_ankle_roll_link"),
    "simple_humanoid_description/urdf/simple_humanoid.urdf": ("l_ankle", "r_ankle"),
    "human_description/robots/human.urdf": ("left_foot", "right_foot"),
    "alexander_description/urdf/alexander_v1.lowerBodyOnly.urdf": ("LEFT_FOOT", "RIGHT_FOOT"),
}


class CorpusUnavailable(RuntimeError):
    """The example-robot-data wheel could not be fetched (the message says why)."""


def cache_dir() -> Path:
    """Folder of the cached corpus (not created)."""
    env = os.environ.get("HOAP3_HIL_CORPUS")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hoap3-hil" / "corpus"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def example_robot_data(fetch: bool = True, timeout_s: float = 900.0) -> Path:
    """Path of the extracted ``robots`` folder of example-robot-data ERD_VERSION (the URDFs
    only). Fetches and extracts it on first use unless `fetch` is False; raises
    CorpusUnavailable with the reason when it cannot."""
    target = cache_dir() / f"example-robot-data-{ERD_VERSION}"
    if (target / ".complete").exists():
        return target / "robots"
    if not fetch:
        raise CorpusUnavailable(f"example-robot-data {ERD_VERSION} is not cached in {target}")
    cache_dir().mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_dir(), prefix=".fetch-") as tmp:
        wheel = Path(tmp) / ERD_WHEEL
        cached = cache_dir() / ERD_WHEEL  # a wheel left there by hand is used, not fetched
        if cached.exists():
            wheel = cached
        else:
            cmd = [
                sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
                "--disable-pip-version-check", "-q", f"example-robot-data=={ERD_VERSION}",
                "-d", tmp,
            ]  # fmt: skip
            try:
                res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
            except (OSError, subprocess.TimeoutExpired) as exc:
                raise CorpusUnavailable(f"pip download example-robot-data failed: {exc}") from None
            if res.returncode != 0 or not wheel.exists():
                lines = (res.stderr or res.stdout or "no output").strip().splitlines() or ["?"]
                raise CorpusUnavailable(f"pip download example-robot-data failed: {lines[-1]}")
        digest = _sha256(wheel)
        if digest != ERD_SHA256:
            raise CorpusUnavailable(f"{wheel.name}: SHA-256 {digest} is not the pinned one")
        staging = Path(tmp) / "extract"
        with zipfile.ZipFile(wheel) as zf:
            for name in zf.namelist():
                if name.startswith(_PREFIX) and name.endswith(".urdf"):
                    out = staging / "robots" / name[len(_PREFIX) :]
                    out.parent.mkdir(parents=True, exist_ok=True)
                    out.write_bytes(zf.read(name))
        (staging / ".complete").write_text(f"example-robot-data {ERD_VERSION} {ERD_SHA256}\n")
        try:
            staging.rename(target)
        except OSError:  # another process got there first
            if not (target / ".complete").exists():
                shutil.rmtree(target, ignore_errors=True)
                staging.rename(target)
    return target / "robots"


def pybullet_data_dir() -> Path | None:
    """pybullet_data's folder (installed with pybullet), or None."""
    try:
        import pybullet_data
    except ImportError:
        return None
    return Path(pybullet_data.getDataPath())


def urdf_files(root: Path) -> list[Path]:
    """Every *.urdf under `root`, sorted (deterministic order)."""
    return sorted(p for p in root.rglob("*.urdf") if p.is_file())
