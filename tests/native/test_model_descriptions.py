"""What a tool reads in the modelDescriptions of both kinds:

* the GUID is a function of the sources and the declaration: two builds of the same
  sources give the same GUID (pythonfmu's own is a new uuid1 every build; build_fmus.py
  ``settle_model_description`` derives it from the archive; the native one from the sources
  digest), and any change of a shipped file changes it;
* every Real start reads back as the double the FMU uses (the ``repr`` of the declared
  value), in both kinds;
* every Real has a unit ("1" where dimensionless), in both kinds, each defined in
  UnitDefinitions.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "fmus" / "native"))
import build_fmus  # noqa: E402
import build_native  # noqa: E402
import codegen  # noqa: E402

pytestmark = pytest.mark.fmu
MODELS = build_native.models()


def description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def both(fmu_dir: Path, model: str) -> dict[str, Path]:
    return {"pythonfmu": fmu_dir / f"{model}.fmu", "native": fmu_dir / "native" / f"{model}.fmu"}


def test_pythonfmu_builds_of_the_same_sources_have_the_same_guid(fmu_dir, tmp_path):
    guids = []
    for run in ("a", "b"):
        (fmu,) = build_fmus.build_all(tmp_path / run, only=["PidController"], native=False, quiet=True)
        guids.append(description(fmu).get("guid"))
    assert guids[0] == guids[1] == description(fmu_dir / "PidController.fmu").get("guid")
    assert guids[0].startswith("{") and len(guids[0]) == 38


def test_the_pythonfmu_guid_follows_every_shipped_file(fmu_dir, tmp_path):
    same, changed = tmp_path / "same.fmu", tmp_path / "changed.fmu"
    shutil.copyfile(fmu_dir / "PidController.fmu", same)
    guid = build_fmus.settle_model_description(
        same, ROOT / "fmus" / "controller" / "pid_fmu.py", "PidController"
    )
    assert guid == description(fmu_dir / "PidController.fmu").get("guid")  # idempotent
    with zipfile.ZipFile(same) as src, zipfile.ZipFile(changed, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "resources/slavemodule.txt":
                data += b"\n"
            dst.writestr(info, data)
    assert (
        build_fmus.settle_model_description(
            changed, ROOT / "fmus" / "controller" / "pid_fmu.py", "PidController"
        )
        != guid
    )


def test_native_builds_of_the_same_sources_have_the_same_guid(fmu_dir, tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "fmus" / "native" / "build_native.py"),
            "--dest",
            str(tmp_path),
            "--only",
            "PidController",
            "--platforms",
            "linux64",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert description(tmp_path / "PidController.fmu").get("guid") == description(
        fmu_dir / "native" / "PidController.fmu"
    ).get("guid")


@pytest.mark.parametrize("model", MODELS)
def test_every_real_start_reads_back_as_the_declared_double(fmu_dir, model):
    script = build_native.fmu_script(model)
    _, decl = codegen.read_declaration(script, model)
    declared = {v.name: v.start for v in decl if v.type == "Real"}
    for kind, fmu in both(fmu_dir, model).items():
        for sv in description(fmu).iter("ScalarVariable"):
            real = sv.find("Real")
            if real is None or real.get("start") is None:
                continue
            text = real.get("start")
            assert text == repr(float(text)), (kind, sv.get("name"), text)  # the shortest exact form
            assert float(text) == float(declared[sv.get("name")]), (kind, sv.get("name"))


@pytest.mark.parametrize("model", MODELS)
def test_every_real_has_a_defined_unit(fmu_dir, model):
    for kind, fmu in both(fmu_dir, model).items():
        root = description(fmu)
        defined = {u.get("name") for u in root.iter("Unit")}
        missing = [
            sv.get("name")
            for sv in root.iter("ScalarVariable")
            if sv.find("Real") is not None and not sv.find("Real").get("unit")
        ]
        assert not missing, (kind, missing)
        used = {
            sv.find("Real").get("unit") for sv in root.iter("ScalarVariable") if sv.find("Real") is not None
        }
        assert used <= defined, (kind, used - defined)
