"""bench.gap: a configuration and its oracle twin in one store, their paired difference in gap.md
computed from the stored rows."""

from bench.config import METHODS
from bench.gap import main, oracle_twin
from bench.presets import resolve
from bench.store import ResultsStore
from bench.tables import selection


def test_the_gap_table_is_the_paired_difference_of_the_stored_rows(tmp_path):
    out = tmp_path / "gap"
    assert main(["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=sg", "--out", str(out),
                 "--quiet", "--workers", "1"]) == 0
    p = resolve("smoke")
    with ResultsStore(out / "results.sqlite", readonly=True) as store:
        rows = store.rows()
    real, oracle = selection(rows, p, ("to",)), selection(rows, oracle_twin(p), ("to",))
    assert len(real) == len(oracle) == 1 and real[0].config_hash != oracle[0].config_hash
    d = real[0].metrics["coverage"] - oracle[0].metrics["coverage"]
    line = next(ln for ln in (out / "gap.md").read_text().splitlines() if ln.startswith(f"| SG | {METHODS['to']} |"))
    assert f"{d:+.2f}" in line


def test_the_gap_refuses_an_oracle_configuration(capsys):
    assert main(["--preset", "smoke", "--set", "mapper.registration.kind=oracle", "--no-run"]) == 2
    assert "oracle" in capsys.readouterr().err
