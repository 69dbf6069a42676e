"""Campaigns that survive trouble (issue 20): workers that die with a killed campaign, a lock against a
second run on one directory, and an ``episodes.csv`` reader that names the file and line of a bad row."""

import os
import signal
import subprocess
import sys
import time

import pytest

from atls_gym.cli import main
from atls_gym.evaluation.campaign import CampaignSpec, read_rows, run_campaign

SPEC = dict(agent="random", scenario="calm", seed=10)


def start_campaign(out, episodes=100000, workers=1):
    """``atls evaluate`` in a child process, long enough to be killed while it runs."""
    argv = ["evaluate", "--agent", "random", "--scenario", "calm", "--seed", "10", "--episodes", str(episodes),
            "--workers", str(workers), "--out", str(out)]
    return subprocess.Popen([sys.executable, "-c", f"import sys; from atls_gym.cli import main; sys.exit(main({argv!r}))"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def wait_for_rows(proc, csv_path, rows=1, timeout=300.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the campaign ended early: {proc.stderr.read()}"
        if os.path.exists(csv_path):
            with open(csv_path, "rb") as fh:
                if fh.read().count(b"\n") > rows:  # the header and the rows
                    return
        time.sleep(0.2)
    raise AssertionError("the campaign wrote no row in time")


def children(pid):
    """Pids of the live (not zombie) processes whose parent is ``pid``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if int(ppid) == pid and state != "Z":
            found.append(int(entry))
    return found


def alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_of_a_campaign_leaves_no_worker_after_2_s(tmp_path):
    out = tmp_path / "camp"
    proc = start_campaign(out, workers=2)
    workers = []
    try:
        wait_for_rows(proc, out / "episodes.csv", rows=2)
        workers = children(proc.pid)
        assert len(workers) >= 2  # the two pool workers (and multiprocessing's resource tracker)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        time.sleep(2.0)
        assert [pid for pid in workers if alive(pid)] == []
    finally:
        for pid in [proc.pid, *workers]:  # processes this test started
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait(timeout=10)


@pytest.mark.slow
def test_a_second_run_on_a_running_campaign_is_refused(tmp_path):
    out = tmp_path / "camp"
    proc = start_campaign(out)
    try:
        wait_for_rows(proc, out / "episodes.csv")
        with pytest.raises(ValueError, match=f"{out} is in use by another campaign \\(pid {proc.pid} holds"):
            run_campaign(CampaignSpec(episodes=100000, **SPEC), str(out), resume=True, plots=False)
        assert main(["evaluate", "--agent", "random", "--scenario", "calm", "--seed", "10", "--episodes", "100000",
                     "--out", str(out), "--resume"]) == 2
    finally:
        proc.kill()
        proc.wait(timeout=10)
    # The lock died with its holder: the campaign resumes (1 episode: those done already suffice).
    result = run_campaign(CampaignSpec(episodes=1, **SPEC), str(out), resume=True, plots=False)
    assert [r["seed"] for r in result.rows] == [10]
    rows = read_rows(str(out / "episodes.csv"))
    assert len({r["seed"] for r in rows}) == len(rows)  # nothing appended twice


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A finished 3-episode campaign: (its directory, the lines of its episodes.csv)."""
    out = tmp_path_factory.mktemp("campaign")
    run_campaign(CampaignSpec(episodes=3, **SPEC), str(out), plots=False)
    with open(out / "episodes.csv", "rb") as fh:
        return out, fh.read().splitlines(keepends=True)


def damaged_copy(tmp_path, campaign, edit):
    src, lines = campaign
    out = tmp_path / "damaged"
    out.mkdir()
    (out / "campaign.json").write_bytes((src / "campaign.json").read_bytes())
    (out / "episodes.csv").write_bytes(b"".join(edit(list(lines))))
    return out


def _cut(line, n):
    return b",".join(line.rstrip(b"\r\n").split(b",")[:n]) + b"\r\n"


@pytest.mark.parametrize("edit,line,match", [
    (lambda L: [L[0], _cut(L[1], 5), *L[2:]], 2, "5 fields, expected 25"),
    (lambda L: [L[0], L[1], L[2].rstrip(b"\r\n") + b",1.0,extra\r\n", L[3]], 3, "27 fields, expected 25"),
    (lambda L: [L[0], L[1], bytes(range(128, 256)) + b"\r\n", L[3]], 3, "not UTF-8 text"),
    (lambda L: [L[0], L[1].replace(b",calm,", b",calm\x00,"), *L[2:]], 2, "a control character"),
    (lambda L: [L[0], L[1].replace(b",calm,", b',"calm,'), *L[2:]], 2, "not a CSV row"),
    (lambda L: [L[0], L[1], L[2].replace(b",True,", b",yes,").replace(b",False,", b",maybe,"), L[3]], 3,
     "must be True or False"),
    (lambda L: [L[0], b"abc" + L[1][L[1].index(b","):], *L[2:]], 2, "seed must be an integer, got 'abc'"),
    (lambda L: [L[0], L[1], b"\r\n", L[3]], 3, "an empty line"),
    (lambda L: [L[0].replace(b"seed", b"sead"), *L[1:]], 1, "are not those of an episodes.csv"),
    (lambda L: [L[0], L[1], L[2], L[1]], 4, "seed 10 again \\(first on line 2\\)"),
])
def test_a_malformed_row_is_a_one_line_error_naming_the_file_and_line(tmp_path, campaign, edit, line, match):
    out = damaged_copy(tmp_path, campaign, edit)
    csv_path = str(out / "episodes.csv")
    with pytest.raises(ValueError, match=f"^{csv_path}, line {line}: .*{match}") as err:
        read_rows(csv_path)
    assert "\n" not in str(err.value)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    with pytest.raises(ValueError, match=f"line {line}: .*{match}"):
        run_campaign(CampaignSpec(episodes=3, **SPEC), str(out), resume=True, plots=False)
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.name != "campaign.lock"}
    assert after == before  # nothing written


def test_a_duplicated_row_never_reaches_the_summary(tmp_path, campaign, capsys):
    out = damaged_copy(tmp_path, campaign, lambda L: [*L, L[2]])
    assert main(["evaluate", "--agent", "random", "--scenario", "calm", "--seed", "10", "--episodes", "3",
                 "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err
    assert f"{out / 'episodes.csv'}, line 5: seed 11 again (first on line 3)" in err
    assert not (out / "summary.json").exists()


def test_a_cut_last_line_is_run_again(tmp_path, campaign):
    out = damaged_copy(tmp_path, campaign, lambda L: [*L[:-1], L[-1][:20]])
    assert [r["seed"] for r in read_rows(str(out / "episodes.csv"))] == [10, 11]
    result = run_campaign(CampaignSpec(episodes=3, **SPEC), str(out), resume=True, plots=False)
    assert [r["seed"] for r in result.rows] == [10, 11, 12]
