"""docker/Dockerfile without a Docker engine: the system libraries SUMO loads, the pinned base, the
numeric user, the constraints file.

Every shared library that ``ldd`` lists for the SUMO binaries (netconvert, sumo) and for libsumo's
extension, as installed in this venv, and that the wheels do not bundle (``eclipse_sumo.libs/``,
``libsumo.libs/``), must come from a Debian package that the Dockerfile's ``apt-get install``
names. Only glibc (libc6, the base image itself) is taken as given. The soname -> package table
below is checked against ``dpkg -S`` when this machine is Debian-based, so it cannot drift.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCKERFILE = ROOT / "docker" / "Dockerfile"
CONSTRAINTS = ROOT / "docker" / "constraints.txt"

# soname -> Debian package (bookworm and trixie use the same names for these).
SONAME_PACKAGE = {
    "libc.so.6": "libc6", "libm.so.6": "libc6", "libdl.so.2": "libc6",
    "libpthread.so.0": "libc6", "librt.so.1": "libc6", "libresolv.so.2": "libc6",
    "ld-linux-x86-64.so.2": "libc6", "ld-linux-aarch64.so.1": "libc6",
    "libstdc++.so.6": "libstdc++6",
    "libgcc_s.so.1": "libgcc-s1",
    "libatomic.so.1": "libatomic1",
    "libz.so.1": "zlib1g",
    "libexpat.so.1": "libexpat1",
    "libGL.so.1": "libgl1",
    "libGLX.so.0": "libglx0",
    "libGLdispatch.so.0": "libglvnd0",
    "libX11.so.6": "libx11-6",
    "libXext.so.6": "libxext6",
    "libXrender.so.1": "libxrender1",
    "libxcb.so.1": "libxcb1",
    "libXau.so.6": "libxau6",
    "libXdmcp.so.6": "libxdmcp6",
    "libbsd.so.0": "libbsd0",
    "libmd.so.0": "libmd0",
}
# In every Debian-based image (Essential: the C library itself); the Dockerfile need not name it.
BASE_PACKAGES = {"libc6"}
KERNEL_SONAMES = {"linux-vdso.so.1", "linux-gate.so.1"}

LDD_LINE = re.compile(r"^\s*(\S+)\s+=>\s+(not found|\S+)")
LDD_DIRECT = re.compile(r"^\s*(/\S+)\s+\(0x")  # the dynamic loader, by path


def _package_dir(name: str) -> Path | None:
    spec = importlib.util.find_spec(name)  # does not import: libsumo would load its libraries
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations)))


def sumo_objects() -> list[Path]:
    sumo, libsumo = _package_dir("sumo"), _package_dir("libsumo")
    if sumo is None or libsumo is None:
        pytest.skip("eclipse-sumo / libsumo wheels not installed")
    objs = [sumo / "bin" / "netconvert", sumo / "bin" / "sumo", *sorted(libsumo.glob("_libsumo*.so"))]
    missing = [str(p) for p in objs if not p.exists()]
    assert not missing and len(objs) >= 3, f"SUMO files not where the wheels put them: {missing}"
    return objs


def system_libraries(objs: list[Path]) -> dict[str, str | None]:
    """soname -> resolved path (None: not found here) of every library ``ldd`` lists that the
    wheels do not bundle."""
    if shutil.which("ldd") is None:
        pytest.skip("no ldd on this machine")
    site = objs[0].parent.parent.parent  # site-packages
    libs: dict[str, str | None] = {}
    for obj in objs:
        out = subprocess.run(["ldd", str(obj)], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines():
            m = LDD_LINE.match(line)
            if m:
                soname, path = m.group(1), m.group(2)
                if path == "not found":
                    libs.setdefault(soname, None)
                    continue
                if Path(path).resolve().is_relative_to(site.resolve()):
                    continue  # bundled in the wheel
                libs[soname] = path
            elif (m := LDD_DIRECT.match(line)):
                libs[Path(m.group(1)).name] = m.group(1)
    for k in KERNEL_SONAMES:
        libs.pop(k, None)
    return libs


def dockerfile_instructions(text: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    out, buf = [], ""
    for raw in text.splitlines():
        line = raw.strip()
        if not buf and (not line or line.startswith("#")):
            continue
        if buf and line.startswith("#"):
            continue  # a comment inside a continued instruction
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        buf += line
        word, _, rest = buf.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


def apt_packages(text: str) -> set[str]:
    """Packages named by ``apt-get install`` (or ``apt install``) in the RUN instructions."""
    pkgs: set[str] = set()
    for word, args in dockerfile_instructions(text):
        if word != "RUN":
            continue
        for cmd in re.split(r"&&|\|\||;|\|", args):
            toks = cmd.split()
            for i, tok in enumerate(toks):
                if tok in ("apt-get", "apt") and "install" in toks[i + 1:]:
                    after = toks[toks.index("install", i) + 1:]
                    pkgs.update(t.split("=")[0] for t in after if not t.startswith("-"))
                    break
    return pkgs


def missing_packages(libs, packages: set[str]) -> dict[str, str]:
    """soname -> package for the libraries whose package the Dockerfile does not install."""
    return {so: SONAME_PACKAGE[so] for so in libs
            if SONAME_PACKAGE[so] not in packages | BASE_PACKAGES}


def dpkg_owners(paths: list[str]) -> dict[str, str]:
    """path -> owning Debian package per ``dpkg -S`` ({} when there is no dpkg). Tries the
    path as given, its real path and its merged-/usr twin."""
    if shutil.which("dpkg") is None or not paths:
        return {}
    variants: dict[str, str] = {}
    for p in paths:
        real = str(Path(p).resolve())
        for v in (p, real):
            variants[v] = p
            if v.startswith("/usr/"):
                variants[v[4:]] = p
            elif v.startswith("/"):
                variants["/usr" + v] = p
    res = subprocess.run(["dpkg", "-S", *variants], capture_output=True, text=True)
    owners: dict[str, str] = {}
    for line in res.stdout.splitlines():
        pkg, sep, path = line.partition(": ")
        if sep and path.strip() in variants and "diversion" not in pkg:
            owners.setdefault(variants[path.strip()], pkg.split(",")[0].split(":")[0].strip())
    return owners


@pytest.fixture(scope="module")
def libs():
    return system_libraries(sumo_objects())


def test_ldd_finds_the_libraries_the_issue_names(libs):
    # the reason this test exists (issue 14): netconvert needs libatomic, libsumo libX11 & co.
    for so in ("libatomic.so.1", "libX11.so.6", "libGL.so.1", "libXext.so.6", "libXrender.so.1"):
        assert so in libs, f"ldd no longer lists {so}: update SONAME_PACKAGE and the Dockerfile"


def test_every_system_library_has_a_known_package(libs):
    unknown = sorted(set(libs) - set(SONAME_PACKAGE))
    assert not unknown, (f"ldd lists libraries with no package in SONAME_PACKAGE: {unknown}; "
                         "add them (dpkg -S <path>) and to the Dockerfile's apt-get install")


def test_soname_table_agrees_with_dpkg(libs):
    found = {so: p for so, p in libs.items() if p is not None}
    owners = dpkg_owners(list(found.values()))
    if not owners:
        pytest.skip("no dpkg here (or it owns none of the libraries)")
    wrong = {so: (SONAME_PACKAGE.get(so), owners[p]) for so, p in found.items()
             if p in owners and SONAME_PACKAGE.get(so) != owners[p]}
    assert not wrong, f"soname: (table, dpkg -S) disagree: {wrong}"


def test_dockerfile_installs_every_sumo_library(libs):
    packages = apt_packages(DOCKERFILE.read_text())
    assert packages, "no apt-get install in docker/Dockerfile"
    missing = missing_packages({so for so in libs if so in SONAME_PACKAGE}, packages)
    assert not missing, f"docker/Dockerfile does not install the packages of {missing}"


def test_a_package_removed_from_the_dockerfile_is_caught(libs):
    text = DOCKERFILE.read_text()
    for so, pkg in (("libatomic.so.1", "libatomic1"), ("libX11.so.6", "libx11-6")):
        cut = re.sub(rf"(?m)^(\s*){re.escape(pkg)}\s*\\\n", "", text)
        assert cut != text, f"{pkg} not on a line of its own in docker/Dockerfile"
        missing = missing_packages({s for s in libs if s in SONAME_PACKAGE}, apt_packages(cut))
        assert missing.get(so) == pkg


def test_base_is_pinned_by_digest_through_a_build_argument():
    ins = dockerfile_instructions(DOCKERFILE.read_text())
    first_from = next(i for i, (w, _) in enumerate(ins) if w == "FROM")
    args = dict(a.split("=", 1) for w, a in ins[:first_from] if w == "ARG" and "=" in a)
    assert "BASE" in args, "ARG BASE=<image>@sha256:<digest> before the first FROM"
    assert re.fullmatch(r"python:3\.11-slim@sha256:[0-9a-f]{64}", args["BASE"]), args["BASE"]
    stages: set[str] = set()
    for w, a in ins:  # every stage starts from ${BASE} or from an earlier stage
        if w != "FROM":
            continue
        image, *rest = a.split()
        assert image in ("${BASE}", "$BASE") or image in stages, f"FROM {a}: not the pinned base"
        if len(rest) == 2 and rest[0].upper() == "AS":
            stages.add(rest[1])


def test_user_is_numeric_and_not_root():
    users = [a for w, a in dockerfile_instructions(DOCKERFILE.read_text()) if w == "USER"]
    assert users, "no USER: the server would run as root"
    for u in users:
        assert re.fullmatch(r"\d+(:\d+)?", u), f"USER {u!r} is not numeric"
    assert int(users[-1].split(":")[0]) != 0


def test_image_installs_from_the_generated_constraints():
    text = DOCKERFILE.read_text()
    assert "docker/constraints.txt" in text and re.search(r"pip install .*-c constraints\.txt", text)
    lines = [ln for ln in CONSTRAINTS.read_text().splitlines() if ln and not ln.startswith("#")]
    assert lines and all(re.fullmatch(r"[A-Za-z0-9._-]+==\S+", ln) for ln in lines), \
        "constraints are name==version lines (no URLs, no local files)"
    names = {re.sub(r"[-_.]+", "-", ln.split("==")[0]).lower() for ln in lines}
    assert "ecoheat" not in names
    assert {"eclipse-sumo", "libsumo", "fastapi", "uvicorn"} <= names


def test_the_constraints_satisfy_the_projects_own_requirements():
    """The image gets versions the project allows (a stale file pinning a release that
    pyproject.toml no longer admits, e.g. sumo-data 1.29 beside eclipse-sumo 1.28, fails here)."""
    import tomllib

    from packaging.requirements import Requirement

    pins = {}
    for ln in CONSTRAINTS.read_text().splitlines():
        if ln and not ln.startswith("#"):
            name, version = ln.split("==")
            pins[re.sub(r"[-_.]+", "-", name).lower()] = version
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    reqs += [Requirement(r) for extra in project["optional-dependencies"].values() for r in extra]
    checked = 0
    for req in reqs:
        name = re.sub(r"[-_.]+", "-", req.name).lower()
        assert name in pins, f"{req.name} is a requirement but not in docker/constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), \
            f"docker/constraints.txt pins {name}=={pins[name]}, pyproject.toml asks {req.specifier}"
        checked += 1
    assert checked >= 20
