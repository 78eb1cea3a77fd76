"""``python -m eval.stiffness``: the stiffness curves of both drives as CSV and PNG, bad input refused."""

import numpy as np
import pytest


def test_stiffness_cli_writes_csv_and_png(tmp_path):
    import csv

    from eval.stiffness import main
    assert main(["--out", str(tmp_path), "--no-time-domain"]) == 0
    rows = list(csv.DictReader(open(tmp_path / "stiffness.csv")))
    assert {r["drive"] for r in rows} == {"traditional", "dual"}
    f = np.array([float(r["frequency_hz"]) for r in rows if r["drive"] == "dual"])
    assert f.min() == pytest.approx(0.1) and f.max() == pytest.approx(2000.0)
    assert (tmp_path / "stiffness.png").stat().st_size > 0
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path), "--x-mm", "500"])
