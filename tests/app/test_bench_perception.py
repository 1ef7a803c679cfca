import json

from app.cli import main


def test_bench_perception_writes_tables_and_records(tmp_path, capsys):
    out = tmp_path / "b"
    assert main(["bench", "perception", "--trials", "1", "--clutter-scenes", "1", "--hard-trials", "1", "--out", str(out), "--quiet",
                 "--set", "generation.backend=hull"]) == 0
    printed = capsys.readouterr().out
    assert "Table I" in printed and "Table II" in printed and "generation.backend=hull" in printed
    data = json.loads((out / "perception.json").read_text())
    assert data["single"]["n"] == len(list((out / "single").iterdir())) > 5
    mean = data["single"]["mean"]
    for key in ("chamfer_mm", "f_2cm", "f_5mm", "total_ms", "registration_ms"):
        assert mean[key]["n"] > 0
    assert 0 <= mean["f_2cm"]["mean"] <= 100
    assert data["cluttered"]["n"] >= 2
    hard = {r["object"] for r in data["rows"]["hard"]}
    assert {"strawberry", "thin_flat_box", "dark_box"} <= hard and any(h.startswith("border:") for h in hard)
    assert "Hard cases" in printed
    one = sorted((out / "single").iterdir())[0]
    assert (one / "session.json").exists() and (one / "objects" / "obj_000" / "perception.json").exists()
