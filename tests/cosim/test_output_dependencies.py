"""ModelStructure of every FMU, both kinds: no output depends directly on an input
(``<Unknown ... dependencies=""/>``), which is what the FMUs do: an output changes in
fmi2DoStep only, never when an input is set at the same communication point.  Without
the attribute every output would depend on every input, and a master that orders
components by dependencies (OMSimulator) sees the closed loop as an algebraic loop."""

from __future__ import annotations

import zipfile
from xml.etree import ElementTree as ET

import build_fmus
import native_helpers as nh
import pytest

from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
H = 5e-5


def all_fmus():
    out = [("pythonfmu", m, p) for m, p in build_fmus.expected_fmus().items()]
    out += [("native", m, p) for m, p in build_fmus.expected_native_fmus().items()]
    return out


FMUS = all_fmus()


@pytest.mark.parametrize("kind,model,path", FMUS, ids=[f"{k}-{m}" for k, m, _ in FMUS])
def test_outputs_declare_no_direct_dependency(fmu_dir, kind, model, path):
    with zipfile.ZipFile(path) as zf:
        md = ET.fromstring(zf.read("modelDescription.xml"))
    outputs = [sv.get("name") for sv in md.find("ModelVariables") if sv.get("causality") == "output"]
    unknowns = md.findall("ModelStructure/Outputs/Unknown")
    assert len(unknowns) == len(outputs) > 0
    for u in unknowns:
        assert u.get("dependencies") == "", (model, u.attrib)


@pytest.mark.parametrize("kind,model,path", FMUS, ids=[f"{k}-{m}" for k, m, _ in FMUS])
def test_outputs_do_not_move_with_the_inputs(fmu_dir, kind, model, path):
    """After 30 steps on the stimulus, inputs set to other values leave every output as
    it was (bit for bit) until the next fmi2DoStep, which then uses them."""
    f = FmuInstance(path, "deps")
    try:
        ins = [n for n, v in f.vars.items() if v.causality == "input" and v.type == "Real"]
        outs = [n for n, v in f.vars.items() if v.causality == "output"]
        for k in range(30):
            for n in ins:
                f.set(n, nh.stimulus(n, k))
            f.do_step(k * H, H)
        before = [f.get(n) for n in outs]
        for n in ins:
            f.set(n, f.get(n) + 0.5)
        assert [f.get(n) for n in outs] == before
        f.do_step(30 * H, H)
        after = [f.get(n) for n in outs]
        assert after != before  # the step moves them (the reference with no inputs too)
    finally:
        f.free()
