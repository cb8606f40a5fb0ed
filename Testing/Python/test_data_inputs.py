"""Named inputs that come from Debian packages (data.SYSTEM): a missing one gives an error that
names the package; an installed one reads as the documented volume."""

import os
import subprocess
import sys

import pytest

import tetracast
from tetracast import data


def test_missing_system_input_names_its_package(monkeypatch):
    monkeypatch.setitem(data.SYSTEM, "colin27", ("/nonexistent/ch2.nii.gz", "mricron-data",
                                                 "Colin27 T1 MRI, 181x217x181, 1 mm"))
    with pytest.raises(data.DataError) as e:
        data.load("colin27")
    assert "mricron-data" in str(e.value) and "apt-get install" in str(e.value)


def test_report_cli_error_for_missing_input(tmp_path):
    env = dict(os.environ)
    pkg_parent = os.path.dirname(os.path.dirname(os.path.abspath(tetracast.__file__)))
    env["PYTHONPATH"] = pkg_parent + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "tetracast", "report", "--input",
                           str(tmp_path / "missing.nii.gz"), "--output", str(tmp_path / "o")],
                          env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          universal_newlines=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "no such data set or file" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.skipif(not os.path.exists(data.SYSTEM["colin27"][0]),
                    reason="mricron-data not installed (apt-get install mricron-data)")
def test_colin27_reads():
    image = data.load("colin27")
    assert image.GetDimensions() == (181, 217, 181)
    assert image.GetScalarRange() == (0.0, 254.0)
