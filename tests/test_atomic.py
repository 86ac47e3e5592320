"""Atomic writes: all or nothing, no temporary left behind, the usual file mode."""

import os
import stat

import pytest

from flowgru.atomic import atomic_path, write_text


def test_write_is_complete_and_readable(tmp_path):
    target = tmp_path / "sub" / "out.txt"
    write_text(target, "hello")
    assert target.read_text() == "hello"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == 0o666 & ~umask
    assert [p.name for p in target.parent.iterdir()] == ["out.txt"]


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this system")
def test_a_fifo_or_device_is_never_replaced_by_an_output(tmp_path, capsys):
    """A review's case (data loss): ``export --onnx NODE --overwrite`` and ``evaluate --out
    FIFO --overwrite`` renamed a new file onto a device node and a FIFO (as root, onto
    /dev/null). Such a target is refused before any work, and by the atomic write itself."""
    from flowgru.atomic import special_file, write_bytes
    from flowgru.cli import main
    from flowgru.errors import ConfigError

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert special_file(fifo) == "a FIFO (named pipe)"
    assert special_file("/dev/null") == "a device" and special_file(tmp_path) is None
    with pytest.raises(ConfigError, match="pipe: is a FIFO \\(named pipe\\), not a file"):
        write_bytes(fifo, b"x")
    argv = ["export", "--onnx", str(fifo), "--overwrite", "--no-check", "--size", "64x32"]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--onnx is a FIFO (named pipe), not a file" in err
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)


def test_a_full_disk_names_the_output_not_the_temporary_file(tmp_path, monkeypatch):
    """A review's case: a full disk during evaluate or export said "output: No space left"
    or "[Errno 28]" without naming the file. The error carries the output's path."""
    import errno
    from pathlib import Path

    from flowgru.atomic import write_bytes

    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)
    target = tmp_path / "metrics.json"
    with pytest.raises(OSError) as err:
        write_bytes(target, b"{}")
    assert err.value.errno == errno.ENOSPC and err.value.filename == str(target)
    assert list(tmp_path.iterdir()) == []  # the temporary file removed


def test_a_writers_own_error_on_a_full_disk_names_the_output(tmp_path, monkeypatch):
    """torch.save on a full disk raises its own RuntimeError ("unexpected pos"), not an
    OSError: with no space left it reads as the full disk of the output, else as itself;
    either way no temporary file is left."""
    import collections
    import errno
    import shutil

    from flowgru import atomic

    usage = collections.namedtuple("usage", "total used free")
    target = tmp_path / "ckpt.pt"
    monkeypatch.setattr(shutil, "disk_usage", lambda _: usage(1 << 30, 1 << 30, 4096))
    with pytest.raises(OSError) as error:
        with atomic.atomic_path(target) as tmp:
            tmp.write_bytes(b"partial")
            raise RuntimeError("[enforce fail at inline_container.cc:672] unexpected pos")
    assert error.value.errno == errno.ENOSPC and error.value.filename == str(target)
    monkeypatch.setattr(shutil, "disk_usage", lambda _: usage(1 << 30, 0, 1 << 30))
    with pytest.raises(RuntimeError, match="unexpected pos"):
        with atomic.atomic_path(target) as tmp:
            raise RuntimeError("unexpected pos")
    assert list(tmp_path.iterdir()) == []
