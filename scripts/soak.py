"""A soak run: many shots in a row on the virtual rig, as the kiosk takes them, with the process's
resources measured along the way.

``python -m scripts.soak --shots 200`` runs:

1. *kiosk mode*: one long-lived station and one headless GL context for the whole run (what the
   kiosk holds), ``--shots`` shots through :func:`app.shoot.kiosk_job.shoot_and_save` into a
   gallery, cycling through a few looks (2, 2 and 1 layers, clean plates: 8, 8 and 4 photos);
2. *context per shot*: ``--per-shot-context`` more shots on the same station where every shot
   creates and releases its own GL context (what the kiosk's shot worker does today).

Measured (:func:`snapshot`): resident memory (``VmRSS``, MiB) and its peak (``VmHWM``), open file
descriptors (``/proc/self/fd``), operating-system threads (``/proc/self/task``) and Python
threads, and the GL objects alive in the long-lived context: for each kind (textures, buffers,
framebuffers, renderbuffers, vertex arrays, programs) how many GL names up to the newest one are
still live objects (``glIs*`` through libglvnd's ``libGL.so.1``), so a renderer that forgets to
release anything shows up as a growing count, whatever Python's garbage collector does. (One
program stays "live" after a shot: GL defers deleting the program last bound until another is
bound; the count is steady, not growing.)

Bounds (stated here, checked at the end, exit status 1 when broken): after ``--warmup`` shots,
RSS grows by less than :data:`RSS_GROWTH_BOUND_MB`; file descriptors, threads and GL objects are
back to exactly their post-warm-up counts; no shot fails; every saved picture verifies against its
SHA-256. The first shots allocate caches (Mesa's shader cache, numpy/OpenCV buffers, the
compositor's kernels), hence the warm-up.

The summary is printed and written as JSON (``--out``, default ``bench-results/soak.json``).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import sys
import tempfile
import threading
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

RSS_GROWTH_BOUND_MB = 50.0
DEFAULT_OUT = Path("bench-results") / "soak.json"

# (focal mm, f-number): 2, 2 and 1 layers of room-spheres at the small output below.
LOOKS = ((50.0, 4.0), (50.0, 8.0), (50.0, 16.0))
OUTPUT_SIZE = (240, 160)
OUTPUT_SIGMA_PX = 2.0
SENSOR_PX = (600, 400)


def small_rig():
    """A small display of the standard rig's physical size (a quarter of the pixels across, 4× the
    pitch): the same optics as the full rig, a quicker simulation (as tests/shoot uses)."""
    from app.optics import Rig

    return Rig(screen_width_px=480, screen_height_px=270, screen_pitch_mm=4 * 0.258)


# ------------------------------------------------------------------------------ measuring

_GL_KINDS = ("Texture", "Buffer", "Framebuffer", "Renderbuffer", "VertexArray", "Program")


class GlObjectCounter:
    """Counts live GL objects of the current context by asking the driver (``glIs*``) about every
    name up to the newest of each kind (a probe object, created and released, gives that)."""

    def __init__(self):
        self._gl = None
        for name in ("libGL.so.1", "libOpenGL.so.0"):
            try:
                self._gl = ctypes.CDLL(name)
                break
            except OSError:
                continue
        if self._gl is not None:
            for kind in _GL_KINDS:
                function = getattr(self._gl, f"glIs{kind}")
                function.restype = ctypes.c_ubyte
                function.argtypes = [ctypes.c_uint]

    @property
    def available(self) -> bool:
        return self._gl is not None

    def count(self, ctx) -> dict[str, int] | None:
        if self._gl is None:
            return None
        # Make ``ctx`` current without ``with ctx:``: leaving that block makes no context current
        # on this EGL backend, which would break the caller's later use of its own context.
        ctx.__enter__()
        if True:
            probes = {
                "Texture": ctx.texture((1, 1), 4),
                "Buffer": ctx.buffer(reserve=4),
                "Renderbuffer": ctx.renderbuffer((1, 1)),
                "Program": ctx.program(vertex_shader="#version 330\nvoid main() { gl_Position = vec4(0.0); }"),
            }
            probes["Framebuffer"] = ctx.framebuffer(color_attachments=[probes["Renderbuffer"]])
            probes["VertexArray"] = ctx.vertex_array(probes["Program"], [])
            newest = {kind: obj.glo for kind, obj in probes.items()}
            for kind in ("VertexArray", "Framebuffer", "Program", "Renderbuffer", "Buffer", "Texture"):
                probes[kind].release()
            counts = {}
            for kind in _GL_KINDS:
                is_live = getattr(self._gl, f"glIs{kind}")
                counts[kind] = sum(1 for name in range(1, newest[kind]) if is_live(name))
        return counts


def _proc_status_kib(field_name: str) -> int:
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(field_name + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field_name}")


@dataclass(frozen=True)
class Snapshot:
    """The process's resources at one moment."""

    shots_done: int
    rss_mb: float
    peak_rss_mb: float
    fds: int
    os_threads: int
    python_threads: int
    gl_objects: dict | None

    @property
    def gl_total(self) -> int | None:
        return None if self.gl_objects is None else sum(self.gl_objects.values())


def snapshot(shots_done: int, *, ctx=None, gl_counter: GlObjectCounter | None = None) -> Snapshot:
    gc.collect()
    return Snapshot(
        shots_done=shots_done,
        rss_mb=round(_proc_status_kib("VmRSS") / 1024.0, 1),
        peak_rss_mb=round(_proc_status_kib("VmHWM") / 1024.0, 1),
        fds=len(os.listdir("/proc/self/fd")),
        os_threads=len(os.listdir("/proc/self/task")),
        python_threads=threading.active_count(),
        gl_objects=None if ctx is None or gl_counter is None else gl_counter.count(ctx),
    )


# -------------------------------------------------------------------------------- running

@dataclass
class SoakPhase:
    """One phase of the run: its snapshots and failures."""

    name: str
    shots: int
    warmup: int
    start: Snapshot | None = None
    after_warmup: Snapshot | None = None
    end: Snapshot | None = None
    series: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    succeeded: int = 0
    wall_s: float = 0.0

    def problems(self, *, rss_bound_mb: float = RSS_GROWTH_BOUND_MB) -> list[str]:
        """What breaks the stated bounds (empty: the phase passed)."""
        out = []
        if self.failures:
            out.append(f"{self.name}: {len(self.failures)} of {self.shots} shots failed")
        base, end = self.after_warmup, self.end
        if base is None or end is None:
            return out + [f"{self.name}: not enough shots to measure after a warm-up of {self.warmup}"]
        growth = end.rss_mb - base.rss_mb
        if not growth < rss_bound_mb:
            out.append(f"{self.name}: RSS grew by {growth:.1f} MB after warm-up (bound {rss_bound_mb:g} MB)")
        for label, a, b in (("file descriptors", base.fds, end.fds), ("OS threads", base.os_threads, end.os_threads),
                            ("Python threads", base.python_threads, end.python_threads),
                            ("GL objects", base.gl_objects, end.gl_objects)):
            if a != b:
                out.append(f"{self.name}: {label} went from {a} to {b} after warm-up")
        return out

    def to_json(self) -> dict:
        def snap(s):
            return None if s is None else asdict(s)

        growth = None if self.after_warmup is None or self.end is None else round(
            self.end.rss_mb - self.after_warmup.rss_mb, 1)
        return {"name": self.name, "shots": self.shots, "warmup": self.warmup, "succeeded": self.succeeded,
                "failed": len(self.failures), "failures": self.failures[:20], "wall_s": round(self.wall_s, 1),
                "rss_growth_after_warmup_mb": growth, "start": snap(self.start),
                "after_warmup": snap(self.after_warmup), "end": snap(self.end),
                "series": [asdict(s) for s in self.series], "problems": self.problems()}


def request_for(scene, shot_number: int):
    from app.optics import OutputFormat, VirtualLens
    from app.shoot.session import ShotRequest

    focal, f_number = LOOKS[shot_number % len(LOOKS)]
    output = OutputFormat(width_px=OUTPUT_SIZE[0], height_px=OUTPUT_SIZE[1], sigma_px=OUTPUT_SIGMA_PX)
    return ShotRequest(scene=scene, lens=VirtualLens(focal, f_number, scene.focus_m, 23.7), output=output)


def run_phase(name: str, station, store, scene, *, shots: int, warmup: int, ctx=None, measure_ctx=None,
              gl_counter: GlObjectCounter | None = None, every: int = 25,
              progress=None) -> SoakPhase:
    """Take ``shots`` shots with ``ctx`` (None: a context per shot); measure with ``measure_ctx``."""
    from app.errors import BokehBoothError
    from app.shoot.kiosk_job import shoot_and_save

    phase = SoakPhase(name, shots, warmup)
    measure = measure_ctx if measure_ctx is not None else ctx
    phase.start = snapshot(0, ctx=measure, gl_counter=gl_counter)
    phase.series.append(phase.start)
    began = time.perf_counter()
    for number in range(shots):
        try:
            shoot_and_save(station, request_for(scene, number), store, gl_context=ctx,
                           extra_record={"soak": {"phase": name, "shot": number}})
            phase.succeeded += 1
        except BokehBoothError as e:
            phase.failures.append({"shot": number, "error": type(e).__name__, "message": str(e)})
        except Exception as e:  # an unexpected error is a soak failure too, with its stack
            phase.failures.append({"shot": number, "error": type(e).__name__, "message": str(e),
                                   "traceback": traceback.format_exc(limit=8)})
        done = number + 1
        if done == warmup:
            phase.after_warmup = snapshot(done, ctx=measure, gl_counter=gl_counter)
            phase.series.append(phase.after_warmup)
        elif done == shots:
            phase.end = snapshot(done, ctx=measure, gl_counter=gl_counter)
            phase.series.append(phase.end)
        elif every and done % every == 0:
            phase.series.append(snapshot(done, ctx=measure, gl_counter=gl_counter))
        if progress is not None:
            progress(phase, done)
    phase.wall_s = time.perf_counter() - began
    if warmup == 0:
        phase.after_warmup = phase.start
    return phase


def verify_gallery(store) -> tuple[int, list[str]]:
    """(entries, problems): every entry's files checked against their SHA-256."""
    from app.errors import StorageError

    problems = []
    entries = store.entries()
    for entry in entries:
        try:
            store.verify(entry.id)
        except StorageError as e:
            problems.append(str(e))
    problems += [f"{p.kind}: {p.path}" for p in store.scan().problems]
    return len(entries), problems


def soak(*, shots: int, per_shot_context: int, warmup: int, gallery: Path, every: int = 25,
         log=print) -> dict:
    """Run both phases on one station and gallery; return the summary (see the module docstring)."""
    from app.gallery.store import GalleryStore
    from app.render.gl import create_headless_context
    from app.render.scene import load_scene
    from app.shoot.station import open_virtual_station

    scene = load_scene("room-spheres")
    store = GalleryStore(gallery, budget_bytes=None, reserve_bytes=None)
    gl_counter = GlObjectCounter()
    started = time.perf_counter()

    def progress(phase, done):
        if done % every == 0 or done == phase.shots:
            last = phase.series[-1]
            log(f"  {phase.name}: {done}/{phase.shots} shots, {len(phase.failures)} failed, "
                f"RSS {last.rss_mb} MB, fds {last.fds}, threads {last.os_threads}"
                + (f", GL objects {last.gl_total}" if last.gl_total is not None else ""))

    with open_virtual_station("ideal", rig=small_rig(), sensor_px=SENSOR_PX) as station:
        ctx = create_headless_context()
        try:
            log(f"kiosk mode: {shots} shots, one station, one GL context")
            kiosk = run_phase("one context", station, store, scene, shots=shots, warmup=warmup, ctx=ctx,
                              gl_counter=gl_counter, every=every, progress=progress)
            per_shot = None
            if per_shot_context:
                log(f"context per shot: {per_shot_context} shots")
                per_shot = run_phase("context per shot", station, store, scene, shots=per_shot_context,
                                     warmup=min(warmup, per_shot_context), ctx=None, measure_ctx=ctx,
                                     gl_counter=gl_counter, every=every, progress=progress)
        finally:
            ctx.release()
    entries, gallery_problems = verify_gallery(store)
    expected = kiosk.succeeded + (per_shot.succeeded if per_shot else 0)
    problems = kiosk.problems() + (per_shot.problems() if per_shot else [])
    if entries != expected:
        problems.append(f"the gallery holds {entries} pictures, {expected} shots succeeded")
    problems += [f"gallery: {p}" for p in gallery_problems]
    return {
        "shots": shots + per_shot_context,
        "failures": len(kiosk.failures) + (len(per_shot.failures) if per_shot else 0),
        "rss_growth_bound_mb": RSS_GROWTH_BOUND_MB,
        "gl_objects_counted": gl_counter.available,
        "gallery_entries": entries,
        "gallery_verified": entries - len([p for p in gallery_problems if "damaged" in p]),
        "wall_s": round(time.perf_counter() - started, 1),
        "phases": [kiosk.to_json()] + ([per_shot.to_json()] if per_shot else []),
        "problems": problems,
        "ok": not problems,
    }


def _print_summary(summary: dict, log=print) -> None:
    log(f"\n{summary['shots']} shots in {summary['wall_s']} s, {summary['failures']} failed; "
        f"gallery: {summary['gallery_entries']} pictures, all checked against their SHA-256")
    for phase in summary["phases"]:
        log(f"[{phase['name']}] {phase['succeeded']}/{phase['shots']} succeeded in {phase['wall_s']} s")
        for label in ("start", "after_warmup", "end"):
            s = phase[label]
            if s is None:
                continue
            gl = "" if s["gl_objects"] is None else f", GL objects {sum(s['gl_objects'].values())} {s['gl_objects']}"
            log(f"  {label:>12} (after {s['shots_done']:>3} shots): RSS {s['rss_mb']:7.1f} MB "
                f"(peak {s['peak_rss_mb']:.1f}), fds {s['fds']}, OS threads {s['os_threads']}, "
                f"Python threads {s['python_threads']}{gl}")
        log(f"  RSS growth after warm-up: {phase['rss_growth_after_warmup_mb']} MB "
            f"(bound {summary['rss_growth_bound_mb']:g} MB)")
    log("OK: within the stated bounds" if summary["ok"] else "PROBLEMS:\n  " + "\n  ".join(summary["problems"]))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--shots", type=int, default=200, help="shots with one long-lived GL context (default 200)")
    parser.add_argument("--per-shot-context", type=int, default=30,
                        help="further shots, each with its own GL context (default 30; 0: skip)")
    parser.add_argument("--warmup", type=int, default=5, help="shots before the baseline snapshot (default 5)")
    parser.add_argument("--every", type=int, default=25, help="snapshot every N shots (default 25)")
    parser.add_argument("--gallery", help="gallery folder to keep (default: a temporary folder, removed)")
    parser.add_argument("--out", default=str(DEFAULT_OUT), help=f"JSON summary (default {DEFAULT_OUT})")


def run(args) -> int:
    if args.shots <= args.warmup:
        print(f"--shots ({args.shots}) must exceed --warmup ({args.warmup})", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="bokeh-soak-") as scratch:
        gallery = Path(args.gallery) if args.gallery else Path(scratch) / "gallery"
        summary = soak(shots=args.shots, per_shot_context=args.per_shot_context, warmup=args.warmup,
                       gallery=gallery, every=args.every)
    summary["gallery"] = str(args.gallery) if args.gallery else "(temporary, removed)"
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    from app.io.atomic import write_json_atomic

    write_json_atomic(out, summary)
    _print_summary(summary)
    print(f"summary written to {out}")
    return 0 if summary["ok"] else 1


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m scripts.soak", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
