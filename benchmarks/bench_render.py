"""Renderer and synthetic-data generator speed (``make bench``; last stdout line = JSON summary).

1. Renderer frames/s at 640×480 with the 8 default objects (about 5,000 faces each) in random
   crowded poses at 0.4–1.6 m, on ONE core (``RAYON_NUM_THREADS=1``, set before the extension
   loads). Target ≥ 50 frames/s. Also timed: the amodal silhouettes of the same 8 instances.
2. The same with 8 **textured** own-object models of 20,480 faces each (``sempose synth
   --models``: BOP PLY files with ``texture_u/texture_v`` and a 1024 × 1024 texture each, written
   here and read through :func:`sempose.synth.models.load_models`), at 640×480 on ONE core.
   Target ≥ 30 frames/s; the built-in set's rate of (1) is measured in the same run.
3. Complete images per core (``compose_image``: poses, collision tests, silhouettes, the
   visibility passes, shading, background and ground truth; no PNG encoding) for both sets, with
   the own set's varied lighting and materials.
4. Generator: complete images/s of ``sempose.synth.generate`` with 2 worker processes (this
   machine has 2 cores), PNG writing of rgb, depth, mask and mask_visib included, process start
   included. Target ≥ 10 images/s.

Each figure is given twice: wall-clock (best of several repeats) and from CPU time (the process's
own CPU seconds for the 1-core renderer; main + worker CPU seconds spread over 2 cores for the
generator). On a shared, oversubscribed machine (the load average is printed) the wall-clock
figures measure the scheduler as much as the code; the CPU-time figures do not.
"""

from __future__ import annotations

import os

os.environ["RAYON_NUM_THREADS"] = "1"  # before sempose._geom starts its thread pool

import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def textured_models(folder: str, n: int = 8) -> str:
    """Writes ``n`` textured BOP models of 20,480 faces each (deformed ellipsoids 60–230 mm with
    a spherical UV map and a 1024² texture) to ``folder/models``; returns that folder."""
    import cv2
    import trimesh

    from sempose.data.bop import compute_model_info
    from sempose.synth.models import write_ply

    d = os.path.join(folder, "models")
    os.makedirs(d, exist_ok=True)
    rng = np.random.default_rng(7)
    info = {}
    for i in range(1, n + 1):
        sphere = trimesh.creation.icosphere(5, 1.0)  # 20,480 faces
        unit = np.asarray(sphere.vertices)
        v = unit * rng.uniform(30, 115, 3)
        v[:, 0] += rng.uniform(-0.4, 0.4) * v[:, 2] ** 2 / 100  # bent: not a quadric
        uv = np.c_[np.arctan2(unit[:, 1], unit[:, 0]) / (2 * np.pi) + 0.5, (unit[:, 2] + 1) / 2]
        small = rng.integers(0, 256, (16, 16, 3)).astype(np.uint8)
        tex = cv2.resize(small, (1024, 1024), interpolation=cv2.INTER_CUBIC)
        tex[(np.arange(1024)[:, None] // 64 + np.arange(1024) // 64) % 2 == 0] //= 2  # checker
        cv2.imwrite(os.path.join(d, f"obj_{i:06d}.png"), tex)
        write_ply(
            os.path.join(d, f"obj_{i:06d}.ply"), v, sphere.faces, uvs=uv, texture_file=f"obj_{i:06d}.png"
        )
        info[str(i)] = compute_model_info(trimesh.Trimesh(v, sphere.faces, process=False))
    with open(os.path.join(d, "models_info.json"), "w") as fh:
        json.dump(info, fh)
    return d


def built_in_set() -> tuple:
    """``(renderer, radii, hull points, obj_ids, plain)`` of the 8 built-in objects."""
    from sempose.render import Renderer
    from sempose.synth.objects import make_objects

    objs = make_objects()
    radii = np.array([np.linalg.norm(o.mesh.vertices, axis=1).max() for o in objs])
    points = [np.asarray(o.mesh.vertices, np.float64) for o in objs]
    return Renderer([o.mesh for o in objs]), radii, points, [o.obj_id for o in objs], [False] * 8


def own_set(models_dir: str) -> tuple:
    """As :func:`built_in_set` for the models of a ``--models`` folder."""
    from sempose.render import Renderer
    from sempose.synth.models import load_models

    user = load_models(models_dir)
    ren = Renderer.from_arrays(*zip(*(m.arrays for m in user.models), strict=True))
    radii = np.array([np.linalg.norm(m.vertices, axis=1).max() for m in user.models])
    points = [m.vertices for m in user.models]
    return ren, radii, points, user.obj_ids, [m.appearance == "plain" for m in user.models]


def bench_renderer(objects: tuple | None = None, frames: int = 60, repeats: int = 5) -> dict[str, float]:
    from sempose.synth.scenes import CameraSpec, SceneConfig, sample_poses

    ren, radii, _, _, _ = objects or built_in_set()
    cam, cfg = CameraSpec(), SceneConfig()
    rng = np.random.default_rng(0)
    draws = [sample_poses(rng, radii, cam, cfg) for _ in range(40)]
    poses = [(R, t) for R, t, placed in draws if len(placed) == len(radii)][:20]  # all 8 placed
    ids = np.arange(8, dtype=np.int64)
    K = cam.K
    covered = np.mean([(ren.render(K, 640, 480, ids, R, t).instance >= 0).mean() for R, t in poses])

    def run(fn) -> tuple[float, float]:
        best_wall, best_cpu = np.inf, np.inf
        for _ in range(repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            for k in range(frames):
                R, t = poses[k % len(poses)]
                fn(R, t)
            best_wall = min(best_wall, (time.perf_counter() - w0) / frames)
            best_cpu = min(best_cpu, (time.process_time() - c0) / frames)
        return best_wall, best_cpu

    wall, cpu = run(lambda R, t: ren.render(K, 640, 480, ids, R, t))
    swall, _ = run(lambda R, t: ren.silhouettes(K, 640, 480, ids, R, t, pad=640))
    print(
        f"renderer: {len(ren)} objects, faces {ren.num_faces}, {covered:.1%} of pixels covered; "
        f"render {wall * 1e3:.2f} ms/frame wall ({1 / wall:.1f} fps), {cpu * 1e3:.2f} ms CPU; "
        f"amodal silhouettes {swall * 1e3:.2f} ms"
    )
    return {
        "fps": 1.0 / wall,
        "fps_cpu": 1.0 / cpu,
        "silhouettes_ms": swall * 1e3,
        "faces": float(np.mean(ren.num_faces)),
    }


def bench_images(objects: tuple, varied: bool, images: int = 40) -> float:
    """Complete images per core (CPU time, one rayon thread): ``compose_image`` with the default
    scene (3-10 objects per image) and the generator's collision tests."""
    from sempose._geom import HullSet
    from sempose.synth.scenes import CameraSpec, SceneConfig, compose_image

    ren, radii, points, obj_ids, plain = objects
    hulls = HullSet(points)
    cam, cfg = CameraSpec(), SceneConfig(varied_lighting=varied)
    c0 = time.process_time()
    gts = 0
    for i in range(images):
        rng = np.random.default_rng([0, 0, i])
        gts += len(compose_image(ren, rng, obj_ids, radii, cam, cfg, hulls=hulls, plain=plain).gt)
    dt = (time.process_time() - c0) / images
    print(
        f"complete images: {images} ({gts} GTs), {dt * 1e3:.1f} ms CPU per image, "
        f"{1 / dt:.1f} images/s per core"
    )
    return 1.0 / dt


def bench_generator(images: int = 160, workers: int = 2) -> tuple[float, float]:
    import resource

    from sempose.synth import SynthConfig, generate

    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    with tempfile.TemporaryDirectory() as tmp:
        cfg = SynthConfig(train_images=images * 3 // 4, test_images=images // 4, seed=0, workers=workers)
        t0, c0 = time.perf_counter(), cpu()
        s = generate(tmp, cfg, progress=False)
        dt, dc = time.perf_counter() - t0, cpu() - c0
        n = sum(s.images.values())
    print(
        f"generator: {n} images ({sum(s.gts.values())} GTs) with {workers} workers in {dt:.2f} s wall "
        f"({n / dt:.1f} images/s), {dc:.2f} CPU s ({n / dc * 2:.1f} images/s on 2 cores)"
    )
    return n / dt, n / dc * 2


def _figure(name: str, value: float, unit: str, baseline: float, baseline_name: str, higher: bool) -> dict:
    ratio = value / baseline
    return {
        "name": name,
        "value": round(value, 3),
        "unit": unit,
        "baseline": baseline,
        "baseline_name": baseline_name,
        "ratio": round(ratio, 3),
        "target": ">= 1.0" if higher else "<= 1.0",
        "pass": bool(ratio >= 1.0 if higher else ratio <= 1.0),
    }


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def main() -> int:
    print(f"load average: {os.getloadavg()}, cpus: {os.cpu_count()} x {_cpu_name()}")
    builtin = built_in_set()
    r = bench_renderer(builtin)
    img_builtin = bench_images(builtin, varied=False)
    with tempfile.TemporaryDirectory() as tmp:
        own = own_set(textured_models(tmp))
    r_own = bench_renderer(own)
    img_own = bench_images(own, varied=True)
    ips_wall, ips_cpu = bench_generator()
    name = "render 640x480, 8 objects x ~5k faces, 1 core"
    own_name = "own objects: render 640x480, 8 textured objects x 20k faces, 1 core"
    note = f"built-in set in the same run: {r['fps_cpu']:.1f} frames/s (CPU time); {_cpu_name()}"
    figures = [
        _figure(name + " (CPU time)", r["fps_cpu"], "frames/s", 50.0, "target budget", True),
        _figure(name + " (wall)", r["fps"], "frames/s", 50.0, "target budget", True),
        _figure(
            "amodal silhouettes, 8 instances, 1 core (wall)",
            r["silhouettes_ms"],
            "ms",
            20.0,
            "one frame at 50 fps",
            False,
        ),
        {
            **_figure(own_name + " (CPU time)", r_own["fps_cpu"], "frames/s", 30.0, "target budget", True),
            "note": note,
        },
        {
            **_figure(own_name + " (wall)", r_own["fps"], "frames/s", 30.0, "target budget", True),
            "note": note,
        },
        {
            **_figure(
                "own objects: complete images (no png), 8 textured x 20k faces, 1 core (CPU time)",
                img_own,
                "images/s",
                round(img_builtin, 3),
                "built-in set's complete images/s, same run",
                True,
            ),
            "target": "informational (textured 20k-face models cost more than the 5k-face set)",
            "pass": True,
        },
        _figure(
            "synth complete png images, 2 workers (wall)", ips_wall, "images/s", 10.0, "target budget", True
        ),
        _figure(
            "synth complete png images, 2 cores (CPU time)", ips_cpu, "images/s", 10.0, "target budget", True
        ),
    ]
    print(json.dumps({"benchmark": "render", "figures": figures}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
