import json
import subprocess
import sys

import pytest

from simcapture.optics import get_lens
from simcapture.optics.report import lens_report, main

from closed_form import SULTANOVA_PMMA_N, thick_lens_efl


def test_report_dict_contents():
    r = lens_report(get_lens("peng2019_10mm_folded"), sag_tolerance_mm=1e-3, n_pupil=800)
    # the lensmaker's equation with Sultanova's published n(587.6 nm) = 1.4906 (4 decimals: ±0.005 mm)
    f_a = thick_lens_efl(1 / 226.656, -1 / 23.164, 10.0, SULTANOVA_PMMA_N[587.6])
    assert r["paraxial"]["efl_mm"] == pytest.approx(f_a, abs=0.006)
    assert r["best_focus"]["criterion"] == "peak"
    assert [f["field_deg"] for f in r["fields"]] == [0.0, 5.0, 10.0, 15.0, 20.0, 26.5]
    assert all("rms_spot_um" in f and "distortion_pct" in f for f in r["fields"])
    assert {z["surface"] for z in r["zones"]} == {"front", "back"}
    assert r["mesh"]["triangles"] > 1000 and r["mesh"]["max_sag_error_mm"] <= 1e-3
    json.dumps(r, allow_nan=False)  # raises on numpy scalars or NaN: the report is plain JSON


def test_cli_json_and_errors(capsys, tmp_path):
    assert main(["report", "asphere_singlet", "--json", "--no-mesh", "--n-pupil", "500"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["lens"] == "asphere_singlet" and out["f_number"] == pytest.approx(44 / 23.5, abs=1e-3)
    assert main(["report", "nonexistent_lens"]) == 2
    assert "valid names" in capsys.readouterr().err
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "surfaces": [{"radius_mm": 10, "material": "PMMA"}]}))
    assert main(["report", str(bad)]) == 2
    assert "semi_aperture_mm" in capsys.readouterr().err


def test_module_entry_point():
    p = subprocess.run([sys.executable, "-m", "simcapture.optics", "report", "ideal", "--no-mesh", "--n-pupil", "300"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and "EFL 44.0000 mm" in p.stdout
