"""requirements.lock: the README and CI install from it, it pins everything an install brings in,
and `locked.differences` tells this environment from the lock's."""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

import locked

ROOT = Path(__file__).resolve().parent.parent


def _name(text: str) -> str:
    return re.sub(r"[-_.]+", "-", text).lower()


def test_readme_and_ci_install_from_the_lock() -> None:
    """The README's two set-up commands and .ci/run pass -c requirements.lock to every pip install."""
    blocks = re.findall(r"```bash\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), re.S)
    ci = (ROOT / ".ci" / "run").read_text()
    installs = [ln for text in (*blocks[:2], ci) for ln in re.findall(r"pip install[^&\n]*", text)
                if "--upgrade pip" not in ln]
    assert len(installs) == 3, installs
    for line in installs:
        assert re.search(r"pip install (--quiet )?-c requirements.lock -e '?\.", line), line
    assert "-e '.[test,live,pandas,cluster]'" in ci and "-e '.[test,live,pandas,cluster]'" in blocks[1]


def test_the_readme_names_the_locked_versions() -> None:
    """The "Reproducible installs" section names the lock's Python, numpy, scipy, eclipse-zenoh
    and OpenBLAS kernel (a refreshed lock needs its paragraph, and its sample output, updated)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("\n## Reproducible installs\n", 1)[1].split("\n## ", 1)[0]
    pins, made_with = locked.read_lock()
    python = ".".join(made_with["python"].split(".")[:2])
    assert (f"(Python {python}, numpy {pins['numpy']}, scipy {pins['scipy']}, "
            f"eclipse-zenoh {pins['eclipse-zenoh']})") in section
    assert f"`{made_with['blas']}` kernel" in section


def test_the_lock_pins_every_package_an_install_brings_in() -> None:
    """Every requirement of pyproject.toml (dependencies and the test, live, pandas extras), and
    theirs in turn as installed here, is pinned: a dependency added without refreshing the lock
    (.ci/lock) fails here."""
    pins, _ = locked.read_lock()
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    todo = [Requirement(r) for r in project["dependencies"]]
    todo += [Requirement(r) for extra in ("test", "live", "pandas")
             for r in project["optional-dependencies"][extra]]
    seen: set[str] = set()
    while todo:
        req = todo.pop()
        name = _name(req.name)
        if name in seen or (req.marker is not None and not req.marker.evaluate({"extra": ""})):
            continue
        seen.add(name)
        assert name in pins, f"{req.name} is not in requirements.lock; refresh it with .ci/lock"
        assert req.specifier.contains(pins[name], prereleases=True), (req, pins[name])
        try:
            todo += [Requirement(r) for r in metadata.requires(req.name) or ()]
        except metadata.PackageNotFoundError:
            pass  # not installed here: its own requirements cannot be read
    assert {"numpy", "scipy", "eclipse-zenoh", "mcap", "msgpack", "pytest"} <= seen


def _lock_text(kernel: str, pins: dict[str, str]) -> str:
    return (f"# python: 3.11.7\n# blas: {kernel}   (a note)\n"
            + "".join(f"{n}=={v}\n" for n, v in pins.items()) + "mcap==1.6.0\n")


def test_the_lock_is_compared_with_this_environment(tmp_path: Path) -> None:
    """`locked.differences` names a numpy, scipy or OpenBLAS kernel other than the lock's (the
    golden digests then skip) and nothing for an environment that is the lock's."""
    from importlib import metadata

    from orchestrator.versions import blas_kernels

    pins, made_with = locked.read_lock()
    assert {"numpy", "scipy", "eclipse-zenoh", "mcap", "msgpack", "pytest"} <= set(pins)
    assert made_with["python"].count(".") == 2 and made_with["blas"]
    here = {name: metadata.version(name) for name in locked.NUMERIC}
    kernels = sorted(set(blas_kernels().values()))
    same = tmp_path / "same.lock"
    same.write_text(_lock_text(kernels[0] if kernels else "SkylakeX", here))
    if len(kernels) <= 1:
        assert locked.differences(same) == []
    other = tmp_path / "other.lock"
    other.write_text(_lock_text("Prescott", {**here, "numpy": "1.0.0"}))
    diff = locked.differences(other)
    assert diff[0] == f"numpy {here['numpy']} (the lock: 1.0.0)"
    if kernels:
        assert diff[1:] == [f"OpenBLAS kernel {'/'.join(kernels)} (the lock's: Prescott)"]
    assert locked.differences(tmp_path / "none.lock") == ["no none.lock"]
