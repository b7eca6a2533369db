"""Every writer's output rule (atr_ros.outputs), through the real command lines on real files: a
FIFO, a device node and a symbolic link given as the output, an output that is an input, a
report folder that holds the user's files, and a run stopped by a signal."""
from __future__ import annotations

import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from std_msgs.msg import String

from atr_ros.bag.reader import BagReader
from atr_ros.bag.writer import BagWriter
from atr_ros.paths import config_path

ATR = [sys.executable, "-m", "atr_ros.cli"]
ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "bags" / "ci_small.mcap"
T0 = 1_700_000_000_000_000_000


@pytest.fixture()
def atr(capsys):
    """`atr ARGS` through its command line's entry point in this process (a subprocess per run
    costs seconds of imports; the signal test below runs real processes), as a CompletedProcess."""
    from atr_ros.cli import main

    def run(*args) -> subprocess.CompletedProcess:
        capsys.readouterr()
        rc = main([str(a) for a in args])
        got = capsys.readouterr()
        return subprocess.CompletedProcess(args, rc, got.out, got.err)
    return run


def one_line(res: subprocess.CompletedProcess, *parts: str) -> str:
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.returncode != 0, res.stderr
    assert len(lines) == 1, res.stderr
    for p in parts:
        assert p in lines[0], lines[0]
    return lines[0]


def small_bag(path: Path) -> Path:
    with BagWriter(path) as w:
        for i in range(3):
            w.write("/chatter", String(data=f"m{i}"), T0 + i)
    return path


@pytest.fixture()
def det_bag(tmp_path):
    """A detections bag `atr fuse` takes (the chapter 5 frames)."""
    from test_fusion_offline import write_detection_bag
    return Path(write_detection_bag(tmp_path / "det.mcap"))


def test_a_fifo_given_as_output_is_refused_and_stays_a_fifo(tmp_path, det_bag, atr):
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    for res in (atr("fuse", det_bag, "-o", fifo),
                atr("detect", SAMPLE, "-o", fifo, "--ns", "/uav1", "--quiet"),
                atr("simulate", config_path("scenarios", "ci_small.yaml"), "-o", fifo, "--quiet"),
                atr("record", "-o", fifo, "--overwrite", "/chatter")):
        one_line(res, "out.fifo", "is a FIFO")
        assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["det.mcap", "out.fifo"]   # no temp file left


def test_a_device_node_given_as_output_is_refused(tmp_path, det_bag, atr):
    node = tmp_path / "null"
    try:
        os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))    # what /dev/null is
    except PermissionError:
        pytest.skip("creating a device node needs root")
    one_line(atr("fuse", det_bag, "-o", node), "null", "is a character device")
    assert stat.S_ISCHR(os.lstat(node).st_mode)


def test_a_symbolic_link_is_followed_and_stays_a_link(tmp_path, det_bag, atr):
    """The documented rule: the file the link names is written; the link stays."""
    real = tmp_path / "results" / "fused.mcap"
    real.parent.mkdir()
    link = tmp_path / "latest.mcap"
    link.symlink_to(real)                           # dangling: names the file to create
    res = atr("fuse", det_bag, "-o", link, "--quiet")
    assert res.returncode == 0, res.stderr
    assert link.is_symlink() and os.readlink(link) == str(real)
    with BagReader(real) as r:
        assert "/atr/fused" in r.topics
    assert sorted(p.name for p in real.parent.iterdir()) == ["fused.mcap"]
    # an existing target is replaced through the link, and a link onto an input is refused
    res = atr("fuse", det_bag, "-o", link, "--quiet")
    assert res.returncode == 0 and link.is_symlink(), res.stderr
    onto_input = tmp_path / "input_link.mcap"
    onto_input.symlink_to(det_bag)
    size = det_bag.stat().st_size
    one_line(atr("fuse", det_bag, "-o", onto_input), "input_link.mcap", "must not be an input")
    assert det_bag.stat().st_size == size


def test_simulate_refuses_to_write_over_its_scenario(tmp_path, atr):
    scenario = tmp_path / "sc.yaml"
    shutil.copy(config_path("scenarios", "ci_small.yaml"), scenario)
    text = scenario.read_text()
    one_line(atr("simulate", scenario, "-o", scenario, "--quiet"), "sc.yaml", "must not be an input")
    link = tmp_path / "out.mcap"
    link.symlink_to(scenario)
    one_line(atr("simulate", scenario, "-o", link, "--quiet"), "out.mcap", "must not be an input")
    assert scenario.read_text() == text


def _evaluate(atr, out: Path, truth: Path, det: Path, *extra) -> subprocess.CompletedProcess:
    return atr("evaluate", "--truth", truth, "--detections", det, "-o", out, "--compare", "--quiet", *extra)


@pytest.fixture(scope="module")
def eval_bags(tmp_path_factory):
    from test_evaluate_cli import write_detections, write_truth
    d = tmp_path_factory.mktemp("eval_bags")
    write_truth(str(d / "truth.mcap"))
    write_detections(str(d / "det.mcap"))
    return d


def test_evaluate_never_deletes_what_it_did_not_write(tmp_path, eval_bags, atr):
    work = tmp_path / "work"
    work.mkdir()
    truth, det = work / "truth.mcap", work / "det.mcap"
    shutil.copy(eval_bags / "truth.mcap", truth)
    shutil.copy(eval_bags / "det.mcap", det)
    (work / "notes.txt").write_text("mine\n")
    before = {p.name: p.read_bytes() for p in work.iterdir()}
    # a folder with other files in it (here: the input bags themselves) is refused ...
    one_line(_evaluate(atr, work, truth, det), "work", "holds files this tool did not write", "--force")
    assert {p.name: p.read_bytes() for p in work.iterdir()} == before
    # ... and with --force only the report's own files are written there
    res = _evaluate(atr, work, truth, det, "--force")
    assert res.returncode == 0, res.stderr
    for name, data in before.items():
        assert (work / name).read_bytes() == data, name
    assert (work / "summary.json").is_file()
    # a report folder is the tool's own: a second run replaces its files, the user's stay
    report = tmp_path / "report"
    assert _evaluate(atr, report, truth, det).returncode == 0
    (report / "mine.txt").write_text("kept\n")
    (report / "points.csv").write_text("stale\n")
    assert _evaluate(atr, report, truth, det).returncode == 0
    assert (report / "mine.txt").read_text() == "kept\n"
    assert (report / "points.csv").read_text().startswith("method,")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]     # no temp folder left


def test_evaluate_refuses_an_output_folder_that_is_a_file_or_an_input(tmp_path, eval_bags, atr):
    truth, det = eval_bags / "truth.mcap", eval_bags / "det.mcap"
    one_line(_evaluate(atr, truth, truth, det), "truth.mcap", "must not be an input")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    one_line(_evaluate(atr, fifo, truth, det), "fifo", "FIFO", "not a folder")


def _wait_for_temp(folder: Path, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if any(p.name.endswith(".tmp") for p in folder.iterdir()):
            return
        time.sleep(0.05)
    raise AssertionError(f"no temporary output appeared in {folder} (exit {proc.poll()})")


def test_a_signal_inside_the_message_decoder_stops_the_read_and_is_no_decoding_error(monkeypatch):
    """A stop signal that lands while rclpy's decoder builds a message raises in the decoder's
    call back into Python, and the extension reports it as its own error ("Unable to convert
    function return value ..."); the bag reader must stop with the signal, not call the message
    undecodable (atr detect then exits 128 + the signal and removes its temporary output)."""
    import atr_ros.bag.reader as reader
    from atr_ros.outputs import Stopped, signals_raise
    real = reader.deserialize_message

    def decoder_hit_by_a_signal(data, cls):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)        # the handler runs here, as it would inside the extension's callback
        except Stopped:
            raise RuntimeError("Unable to convert function return value to a Python type!") from None
        return real(data, cls)

    monkeypatch.setattr(reader, "deserialize_message", decoder_hit_by_a_signal)
    with pytest.raises(Stopped) as stopped:
        with signals_raise(), BagReader(SAMPLE) as r:
            for _ in r.decoded():
                pass
    assert stopped.value.signum == signal.SIGTERM


@pytest.mark.parametrize("where", ["__init__", "start"])
def test_a_signal_while_a_bag_writer_starts_leaves_no_temporary_file(tmp_path, monkeypatch, where):
    """Between the temporary file's creation and a started writer (before any `with` could
    clean up), a signal raised as Stopped takes the file with it."""
    import mcap.writer
    from atr_ros.bag.writer import BagWriter
    from atr_ros.outputs import Stopped

    def hit(*args, **kwargs):
        raise Stopped(signal.SIGTERM)
    monkeypatch.setattr(mcap.writer.Writer, where, hit)
    with pytest.raises(Stopped):
        BagWriter(tmp_path / "out.mcap")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_during_detect_removes_its_temporary_file(tmp_path, sig):
    out = tmp_path / "out.mcap"
    proc = subprocess.Popen(ATR + ["detect", str(SAMPLE), "-o", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _wait_for_temp(tmp_path, proc)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + sig, err
    assert f"stopped by {signal.Signals(sig).name}" in err
    assert list(tmp_path.iterdir()) == []
