"""`rtctl doctor`: is this machine ready to run the rig?  One line per check,
each with what to do about a problem.

Checks: Python and package versions; whether Quanser's HIL SDK
(`quanser.hardware`) imports and which Quanser cards it can open; real-time
privileges (SCHED_FIFO, RLIMIT_RTPRIO, RLIMIT_MEMLOCK; the Windows priority
class); the CPU frequency governor; serial ports; whether a display exists
for the Rerun viewer.  It probes the SDK with importlib directly: rtctl never
imports drivers/.  Works on Linux and Windows.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import shutil
import sys
import time
from importlib import metadata
from pathlib import Path

# The library is imported inside the functions below: `rtctl` imports every command module
# to build its parser, and `rtctl --help` must not load the kernels (numba: seconds when cold).

OK, WARN, FAIL, INFO = "ok", "warn", "FAIL", "info"
PACKAGES = ("rtctl", "numpy", "scipy", "rerun-sdk", "pyarrow", "pyserial", "matplotlib")
CARD_TYPES = ("qube_servo2_usb", "qube_servo3_usb", "q2_usb", "q8_usb")
SDK_HINT = ("install Quanser's HIL SDK wheel (not on PyPI): Windows: pip install the .whl from "
            "%QUARC_DIR%\\python or the SDK's python folder; Linux: sudo apt install python3-quanser-apis "
            "(Quanser's apt repository) and use a venv created with --system-site-packages")


def register(subparsers) -> None:
    p = subparsers.add_parser("doctor", help="check this machine: SDK, cards, real-time privileges, ports, display",
                              description=__doc__.splitlines()[0])
    p.add_argument("--no-cards", action="store_true", help="do not try to open Quanser cards")
    p.add_argument("--json", action="store_true", help="print the checks as JSON")
    p.set_defaults(func=run_doctor)


def check_python() -> list[tuple]:
    v = sys.version_info
    status = OK if v >= (3, 11) else FAIL
    out = [(status, "python", f"{platform.python_implementation()} {platform.python_version()} "
            f"({sys.executable}) on {platform.system()} {platform.release()}",
            "" if status == OK else "rtctl needs Python >= 3.11")]
    for name in PACKAGES:
        try:
            out.append((OK, name, metadata.version(name), ""))
        except metadata.PackageNotFoundError:
            out.append((FAIL, name, "not installed", "pip install -e '.[test]' from the repository"))
    from ...core import jit
    t0 = time.perf_counter()
    importlib.import_module("rtctl.control.hiftc_kernel")   # compiles once, then loads the cache
    took = f" (ready in {time.perf_counter() - t0:.1f} s)" if jit.ENABLED else ""
    out.append((OK if jit.ENABLED else WARN, "kernels", jit.describe() + took,
                "" if jit.ENABLED else "pip install numba (a lockstep run is ~2.5x slower without it); "
                                       "RTCTL_JIT=0 turns it off on purpose"))
    return out


def check_sdk(try_cards: bool) -> list[tuple]:
    try:
        hw = importlib.import_module("quanser.hardware")
    except Exception as e:   # ImportError, or a broken install raising anything at import
        return [(INFO, "quanser sdk", f"quanser.hardware does not import ({type(e).__name__}: {e})",
                 f"only needed on the rig PC: {SDK_HINT}")]
    where = getattr(hw, "__file__", "?")
    out = [(OK, "quanser sdk", f"quanser.hardware imports ({where})", "")]
    if not try_cards:
        return out + [(INFO, "quanser cards", "not probed (--no-cards)", "")]
    found = []
    for card_type in CARD_TYPES:
        card = None
        try:
            card = hw.HIL()
            card.open(card_type, "0")
            found.append(card_type)
        except Exception as e:
            msg = _hil_message(e)
            out.append((INFO, f"card {card_type}", f"not opened: {msg}", ""))
        finally:
            try:
                if card is not None:
                    card.close()
            except Exception:
                pass
    if found:
        out.append((OK, "quanser cards", "opened: " + ", ".join(f"{c} 0" for c in found), ""))
    else:
        out.append((WARN, "quanser cards", "no card opened with identifier 0",
                    "connect and power the QUBE / Q2-USB / Q8-USB, close QUARC models using it, "
                    "Linux: install the udev rules in deploy/udev (docs/quanser.md)"))
    return out


def _hil_message(e: BaseException) -> str:
    try:
        text = str(e.get_error_message()).strip()
    except Exception:
        text = str(e).strip() or type(e).__name__
    return " ".join(text.split())


def check_realtime() -> list[tuple]:
    if sys.platform == "win32":
        return _check_realtime_windows()
    out = []
    try:
        import resource
    except ImportError:
        resource = None
    if resource is not None and hasattr(resource, "RLIMIT_RTPRIO"):
        soft, hard = resource.getrlimit(resource.RLIMIT_RTPRIO)
        out.append((OK if soft >= 80 or soft == resource.RLIM_INFINITY else WARN, "rlimit rtprio",
                    f"soft {_lim(resource, soft)}, hard {_lim(resource, hard)}",
                    "" if soft >= 80 or soft == resource.RLIM_INFINITY else
                    "install deploy/limits.d/90-rtctl.conf and add the operator to group rtctl, then log in again"))
    if resource is not None and hasattr(resource, "RLIMIT_MEMLOCK"):
        soft, hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
        good = soft == resource.RLIM_INFINITY or soft >= 512 * 2 ** 20
        out.append((OK if good else WARN, "rlimit memlock", f"soft {_lim(resource, soft, 'B')}",
                    "" if good else "mlockall needs it: install deploy/limits.d/90-rtctl.conf (memlock unlimited)"))
    if hasattr(os, "sched_setscheduler") and hasattr(os, "SCHED_FIFO"):
        try:
            before = os.sched_getscheduler(0), os.sched_getparam(0)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os.sched_setscheduler(0, before[0], before[1])
            out.append((OK, "sched_fifo", "allowed (tried priority 1 and reverted)", ""))
        except PermissionError:
            out.append((WARN, "sched_fifo", "not permitted for this user",
                        "give group rtctl an rtprio limit (deploy/limits.d) or run the systemd unit in deploy/"))
        except OSError as e:
            out.append((WARN, "sched_fifo", f"unavailable ({e})", "a PREEMPT_RT or standard Linux kernel is needed"))
    return out


def _lim(resource, v, unit="") -> str:
    if v == resource.RLIM_INFINITY:
        return "unlimited"
    if unit == "B":
        return f"{v / 2 ** 20:.0f} MiB"
    return str(v)


def _check_realtime_windows() -> list[tuple]:
    try:
        import ctypes
        k32 = ctypes.windll.kernel32
        cls = k32.GetPriorityClass(k32.GetCurrentProcess())
        names = {0x20: "normal", 0x80: "high", 0x100: "realtime", 0x4000: "below normal",
                 0x8000: "above normal", 0x40: "idle"}
        return [(INFO, "priority class", names.get(cls, hex(cls)),
                 "rtctl run raises it where it can; for a dedicated rig PC see deploy/WINDOWS.md "
                 "(high performance power plan, no sleep)")]
    except Exception as e:
        return [(INFO, "priority class", f"unknown ({e})", "see deploy/WINDOWS.md")]


def check_cpu_governor() -> list[tuple]:
    files = sorted(Path("/sys/devices/system/cpu").glob("cpu[0-9]*/cpufreq/scaling_governor"))
    if not files:
        return [(INFO, "cpu governor", "no cpufreq interface (VM, Windows or fixed clock)", "")]
    govs = {}
    for f in files:
        try:
            govs.setdefault(f.read_text().strip(), []).append(f.parent.parent.name)
        except OSError:
            pass
    good = set(govs) == {"performance"}
    text = ", ".join(f"{g} ({len(c)} cpus)" for g, c in govs.items())
    return [(OK if good else WARN, "cpu governor", text,
             "" if good else "sudo deploy/setup-rig.sh --apply sets 'performance' (it prints what it changed)")]


def check_serial() -> list[tuple]:
    try:
        from serial.tools import list_ports
    except ImportError:
        return [(FAIL, "serial ports", "pyserial missing", "pip install pyserial")]
    ports = [p.device for p in list_ports.comports()]
    if ports:
        return [(OK, "serial ports", ", ".join(ports), "")]
    return [(INFO, "serial ports", "none found",
             "only needed for the serial rig: plug it in (Linux: user in group dialout)")]


def check_display() -> list[tuple]:
    viewer = shutil.which("rerun") or shutil.which("rerun", path=str(Path(sys.executable).parent))
    if sys.platform == "win32" or sys.platform == "darwin":
        has = True
        text = "desktop session"
    else:
        has = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
        text = f"DISPLAY={os.environ.get('DISPLAY', '')!r} WAYLAND_DISPLAY={os.environ.get('WAYLAND_DISPLAY', '')!r}"
    out = [(OK if has else INFO, "display", text if has else f"none ({text})",
            "" if has else "no local viewer: use --viewer serve and connect a viewer from another machine, "
                           "or record and open the .rrd later")]
    out.append((OK if viewer else INFO, "rerun viewer", viewer or "the `rerun` executable is not on PATH",
                "" if viewer else "pip install rerun-sdk provides it (in this environment's bin/Scripts)"))
    return out


def collect(try_cards: bool = True) -> list[tuple]:
    checks = []
    for fn in (check_python, lambda: check_sdk(try_cards), check_realtime, check_cpu_governor,
               check_serial, check_display):
        try:
            checks += fn()
        except Exception as e:           # a doctor never crashes on a strange machine
            checks.append((WARN, getattr(fn, "__name__", "check"), f"check failed: {type(e).__name__}: {e}", ""))
    return checks


def run_doctor(args) -> int:
    checks = collect(try_cards=not args.no_cards)
    if args.json:
        print(json.dumps([dict(zip(("status", "check", "result", "fix"), c)) for c in checks], indent=1))
    else:
        for status, name, result, fix in checks:
            line = f"{status:<4}  {name:<16} {result}"
            print(line + (f"  -> {fix}" if fix else ""))
    return 1 if any(c[0] == FAIL for c in checks) else 0
