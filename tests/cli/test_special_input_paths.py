"""A FIFO or a device given as a recording or a configuration is refused in one line,
never read: a FIFO would block every command for good, /dev/zero would grow its memory
without bound. The watchdog unblocks a reader stuck on the FIFO, so a regression fails
instead of hanging."""

import os
import threading

import pytest

from redimu_gcs.cli.main import main

COMMANDS = (["replay"], ["report"], ["calibrate"])


def _run_guarded(capsys, argv, fifo=None):
    """main(argv) with a watchdog that, after 10 s, opens `fifo` for writing and closes it
    (a reader blocked in open then sees end of file): returns (exit code, stderr, whether
    the watchdog had to fire)."""
    done, fired = threading.Event(), []

    def watchdog():
        if not done.wait(10.0) and fifo is not None:
            fired.append(True)
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))

    threading.Thread(target=watchdog, daemon=True).start()
    try:
        code = main([str(a) for a in argv])
    finally:
        done.set()
    return code, capsys.readouterr().err.strip(), bool(fired)


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "flight.tlog"
    os.mkfifo(path)
    return path


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: c[0])
def test_a_fifo_as_a_recording_is_refused_without_reading_it(command, fifo, tmp_path, capsys):
    argv = [*command, fifo] + (["--out", tmp_path / "n.yaml"] if command == ["calibrate"] else [])
    code, err, fired = _run_guarded(capsys, argv, fifo)
    assert not fired, "the command blocked on the FIFO"
    assert code == 2 and err == f"redimu-gcs: error: {fifo}: is a FIFO, not a recording file"


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom", "/dev/null"])
def test_a_character_device_as_a_recording_is_refused(device, capsys):
    code, err, _ = _run_guarded(capsys, ["replay", device])
    assert code == 2
    assert err == f"redimu-gcs: error: {device}: is a character device, not a recording file"


@pytest.mark.parametrize("device", ["/dev/zero", "fifo"])
def test_a_fifo_or_device_as_the_configuration_is_refused(device, fifo, capsys):
    path = fifo if device == "fifo" else device
    code, err, fired = _run_guarded(capsys, ["replay", "--config", path, "x.tlog"], fifo)
    assert not fired
    kind = "a FIFO" if device == "fifo" else "a character device"
    assert code == 2 and err == f"redimu-gcs: error: {path}: is {kind}, not a configuration file"


def test_a_configuration_too_large_to_be_one_is_refused(tmp_path, capsys):
    big = tmp_path / "big.yaml"
    big.write_text("# padding\n" * 200_000)
    code, err, _ = _run_guarded(capsys, ["replay", "--config", big, "x.tlog"])
    assert code == 2 and err.startswith(f"redimu-gcs: error: {big}: 2000000 bytes, larger than any "
                                        "configuration file")
