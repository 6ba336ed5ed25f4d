"""Start-up failures worded for the user: a port that does not open, a silent input, a bad encoding, a missing model."""

from __future__ import annotations

import errno
import os
import pty

import pytest
import serial

from usv_docking.startup import SilenceWatch, encoding_hint, model_file_hint, silent_topic_hint
from usv_docking.stm32.link import SerialLink, open_error_hint

pytestmark = pytest.mark.py38


def test_a_missing_port_names_the_port_and_the_adapter_check(tmp_path):
    port = str(tmp_path / "ttyUSB7")
    link = SerialLink(port)
    assert not link.open(now=0.0)
    kind, text = link.open_problem
    assert kind == "missing"
    assert port in text and "/dev/serial/by-id" in text


def test_a_port_held_by_another_process_is_busy_and_says_how_to_find_it():
    master, slave = pty.openpty()
    path = os.ttyname(slave)
    holder = serial.Serial(path, 115200, timeout=0, exclusive=True)
    try:
        link = SerialLink(path)
        assert not link.open(now=0.0)
        kind, text = link.open_problem
        assert kind == "busy", text
        assert "fuser -v %s" % path in text
        holder.close()
        # Retried on the reconnect interval, not before; then it opens and the problem is gone.
        link.poll(now=0.1)
        assert not link.connected
        link.poll(now=1.0)
        assert link.connected and link.open_problem is None
        link.close()
    finally:
        holder.close()
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("code", [errno.EACCES, errno.EPERM])
def test_permission_denied_points_at_the_dialout_group(code):
    def factory(port, *_a):
        raise serial.SerialException(code, "could not open port %s: [Errno %d] Permission denied" % (port, code))

    link = SerialLink("/dev/ttyACM0", serial_factory=factory)
    assert not link.open(now=0.0)
    kind, text = link.open_problem
    assert kind == "permission"
    assert "/dev/ttyACM0" in text and "dialout" in text


def test_an_unknown_failure_keeps_the_os_message():
    kind, text = open_error_hint("/dev/ttyS9", OSError(errno.EIO, "Input/output error"))
    assert kind == "other" and "/dev/ttyS9" in text and "Input/output error" in text


def test_silence_is_reported_once_then_its_end_once():
    w = SilenceWatch(10.0, now=0.0)
    assert [w.check(t) for t in (1.0, 9.9)] == [None, None]
    assert w.check(10.0) == "silent"
    assert [w.check(t) for t in (11.0, 50.0)] == [None, None]  # said once
    w.heard(51.0)
    assert w.check(51.1) == "back"
    assert w.check(52.0) is None
    # Silent again after it came back: said again.
    assert w.check(61.0) == "silent"


def test_a_steady_input_is_never_reported():
    w = SilenceWatch(2.0, now=0.0)
    out = []
    for i in range(100):
        w.heard(i * 0.1)
        out.append(w.check(i * 0.1 + 0.05))
    assert out == [None] * 100


def test_silence_watch_refuses_a_non_positive_timeout():
    with pytest.raises(ValueError):
        SilenceWatch(0.0, now=0.0)


def test_hints_name_the_topic_and_the_fix(tmp_path):
    t = silent_topic_hint("/camera/fisheye1/image_raw", 10.0, "image")
    assert "/camera/fisheye1/image_raw" in t and "rostopic hz" in t
    e = encoding_hint("/camera/fisheye1/image_raw", "bgr8")
    assert "bgr8" in e and "mono8" in e
    assert "model:=" in model_file_hint(str(tmp_path / "nope.pt"))
    assert "model:=" in model_file_hint("")
    there = tmp_path / "there.pt"
    there.write_bytes(b"x")
    assert model_file_hint(str(there)) == ""  # the file is there: what is wrong with it is the loader's to say
