"""packaging/image_test.py's reading of a crash in serial.log (the booted image itself: `make
image-test`). The sample lines are the kernel's, systemd's, Python's faulthandler's and the appliance
session's own formats (the last two copied from a crash on the booted image)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _image_test():
    spec = importlib.util.spec_from_file_location("image_test", REPO / "packaging" / "image_test.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_kernels_and_systemds_lines_on_a_fault_are_collected_and_nothing_else():
    image_test = _image_test()
    serial = "\n".join([
        "[  301.223] systemd[1]: Started bokeh-booth-kiosk.service - Bokeh Booth kiosk.",
        "[  410.882] llvmpipe-1[612]: segfault at 7f3a00000010 ip 00007f3a9c1d2e4f sp 00007f3a2bffe9a0 error 4 "
        "in swrast_dri.so[7f3a9b800000+1a3c000] likely on CPU 2 (core 2, socket 0)",
        "[  410.901] traps: bokeh-booth[598] general protection fault ip:7f3a9c1d2e4f sp:7f3a2bffe9a0 error:0",
        "[  411.020] systemd[1]: bokeh-booth-kiosk.service: Main process exited, code=dumped, status=11/SEGV",
        "[  236.515] bokeh-booth[394]: Fatal Python error: Segmentation fault",
        "[  236.966] bokeh-booth[369]: 2026-12-20 15:03:37,315 ERROR app.appliance.session: session: the kiosk "
        "exited with status -11; ending the session (systemd restarts it)",
        "[  450.000] systemd[1]: bokeh-booth-kiosk.service: Main process exited, code=killed, status=6/ABRT",
        "[  520.000] systemd[1]: bokeh-booth-kiosk.service: Main process exited, code=killed, status=9/KILL",
        "[  520.100] bokeh-booth[364]: 2026-12-20 15:10:10,789 ERROR app.appliance.session: session: the kiosk "
        "exited with status -9; ending the session (systemd restarts it)",
        "[  530.000] kiosk: focus -> shooting",
    ])
    faults = image_test.native_faults(serial)
    assert len(faults) == 6      # not the test's own SIGKILL
    assert "swrast_dri.so" in faults[0] and "general protection" in faults[1] and "status=11/SEGV" in faults[2]
    assert "Segmentation fault" in faults[3] and "status -11" in faults[4] and "status=6/ABRT" in faults[5]
    assert image_test.native_faults("[ 1.0] kiosk started (0 pictures)\n") == []


def test_the_test_copy_prints_the_kernels_info_messages_on_the_console():
    image_test = _image_test()
    settings = dict(line.split(" = ") for line in image_test.SYSCTL_TEXT.splitlines() if " = " in line)
    # console_loglevel 7: KERN_INFO (6), the level of the unhandled-signal line, reaches the console.
    assert int(settings["kernel.printk"].split()[0]) >= 7
    assert settings["debug.exception-trace"] == "1"


def test_the_emulated_cpu_has_no_avx_unless_asked(monkeypatch, tmp_path):
    """The booted image runs under TCG without AVX (llvmpipe's AVX path segfaults under QEMU 7.2's
    TCG, never on a real CPU: packaging/README.md); IMAGE_TEST_CPU chooses another model."""
    image_test = _image_test()

    def cpu_of(command):
        return command[command.index("-cpu") + 1]

    monkeypatch.delenv("IMAGE_TEST_CPU", raising=False)
    args = (tmp_path / "disk.img", tmp_path, (800, 600), tmp_path / "vars.fd")
    assert cpu_of(image_test.qemu_command(*args)) == "max,avx=off,avx2=off"
    monkeypatch.setenv("IMAGE_TEST_CPU", "max")
    assert cpu_of(image_test.qemu_command(*args)) == "max"
