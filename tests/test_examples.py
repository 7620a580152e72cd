"""The scripts of examples/ run as a researcher would run them (the quick ones in the unit loop), and print what
they promise."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def example(name: str, *args, cwd=None, timeout_s: float = 300.0) -> str:
    p = subprocess.run([sys.executable, str(EXAMPLES / name), *map(str, args)], capture_output=True, text=True,
                       timeout=timeout_s, cwd=cwd)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr, p.stderr[-3000:]
    return p.stdout


def test_every_example_is_tested_here():
    tested = set(re.findall(r'example\("(\w+\.py)"', Path(__file__).read_text()))
    assert tested == {p.name for p in EXAMPLES.glob("*.py")}


def test_paper_figures(tmp_path):
    out = example("paper_figures.py", "--duration", 4, "--out", tmp_path)
    assert out.count("final errors") == 2
    for name in ("paper-fixed", "paper-switching"):
        assert {p.name for p in (tmp_path / name).iterdir()} == {"centroid_x.png", "centroid_y.png", "heading.png",
                                                                 "path.png", "formation.png"}


def test_gain_study_over_seeds():
    out = example("gain_study.py", "--duration", 3, "--seeds", 2, "--workers", 2)
    rows = [ln.split() for ln in out.splitlines()[1:]]
    assert [r[0] for r in rows] == ["0.5", "1", "2", "4"] and all(float(x) >= 0 for r in rows for x in r[1:])


def test_crossing_with_and_without_the_safety_filter():
    out = example("crossing_safety.py", "--duration", 40)
    least = [float(x) for x in re.findall(r"least distance ([0-9.]+) m", out)]
    assert len(least) == 2 and least[0] >= 0.29 and least[1] < 0.2, out  # the filter keeps the radius (0.3 m)


def test_adaptive_gains_against_the_tuned_ones():
    out = example("adaptive_gains.py", "--duration", 6)
    assert out.count("adaptive (defaults)") == 2 and out.count("tuned to the bound") == 2


@pytest.mark.processes
def test_distributed_run_from_python(tmp_path):
    out = example("distributed_run.py", "--duration", 2, "--out", tmp_path / "run", cwd=tmp_path)
    assert "equal bit for bit: True" in out and (tmp_path / "run" / "metrics.json").is_file()


def test_network_trigger(tmp_path):
    out = example("network_trigger.py", "--duration", 3, "--workers", 1, "--out", tmp_path / "t.png")
    rows = [ln.split() for ln in out.splitlines()[1:-1]]
    sent = [float(r[1].rstrip("%")) for r in rows]  # threshold 0: every step a value moved at all
    assert len(rows) == 8 and sent[0] > 99.0 and sent[-1] < 10.0 and sent == sorted(sent, reverse=True)
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_range_sweep(tmp_path):
    out = example("range_sweep.py", "--ranges", "0.7:1.3:2", "--seeds", 1, "--duration", 20, "--workers", 1,
                  "--out", tmp_path / "r.png")
    rows = [ln.split() for ln in out.splitlines()[1:-1]]
    split = {(r[0], r[1]): float(r[-1].rstrip("%")) for r in rows}
    assert split[("True", "0.7")] == split[("True", "1.3")] == 0.0  # maintained: never split
    assert split[("False", "0.7")] > 50.0 and split[("False", "1.3")] == 0.0  # free: split at 0.7 m, not at 1.3 m
    assert (tmp_path / "r.png").is_file()


def test_realtime_delay():
    """Delay 0 is simulate's run (range-limited settles at 40.7 s, the summary's figure); one step of staleness,
    uniform or by a realtime run's wake order, takes it elsewhere (not settled by 45 s). A scenario without
    [communication] is one line."""
    out = example("realtime_delay.py", "--delays", "0,1", "--wake-seeds", 1, "--duration", 45)
    rows = [ln.split() for ln in out.splitlines()[1:]]
    assert [r[:3] for r in rows] == [["delay", "0", "own"], ["delay", "1", "own"], ["wake", "0", "own"]]
    assert rows[0][-2:] == ["40.7", "s"]
    assert all(r[-1] == "never" and float(r[5]) > 0.5 for r in rows[1:])  # at 45 s
    p = subprocess.run([sys.executable, str(EXAMPLES / "realtime_delay.py"), "--scenario", "paper-fixed"],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and p.stderr.strip() == "--scenario: 'paper-fixed' has no [communication]; give one " \
                                                     "with a range"


def test_settling_ways():
    out = example("settling_ways.py", "--starts", 2, "--gains", "2,5", "--duration", 6)
    rows = out.splitlines()[1:]
    assert [r.split()[1] for r in rows] == ["2:", "5:"]
    assert all("disconnected samples 0" in r for r in rows)  # maintained: never split
