"""Perception timings and label-similarity numbers: ``python benchmarks/perception.py``.

Prints three tables: oracle detection time per frame (clean and noisy, built-in simulator frames
at 160x120 and 300x300), text-embedding cost (model load, per new label alone and batched, cached
hits), the foundation path with tiny random checkpoints (proves the path runs; not a speed
figure for real models), and label cosine similarities of look-alike and unrelated type pairs.
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

PAIRS = (
    ("Mug", "Cup"), ("Mug", "Sofa"), ("Bowl", "Plate"), ("Pot", "Pan"), ("SoapBar", "SoapBottle"),
    ("Book", "Laptop"), ("CoffeeTable", "SideTable"), ("CoffeeTable", "DiningTable"), ("Sofa", "ArmChair"),
    ("Apple", "Tomato"), ("Mug", "Apple"), ("Television", "Toilet"), ("Fridge", "Bed"),
)  # fmt: skip


def _frames(width: int, height: int, n: int):
    from dsg_env.sim.builtin.simulator import BuiltinConfig, BuiltinSimulator

    sim = BuiltinSimulator(BuiltinConfig(width=width, height=height))
    frames = [sim.reset("FloorPlan1", seed=0)]
    actions = ("RotateRight", "MoveAhead", "LookDown", "RotateLeft", "LookUp", "RotateRight")
    while len(frames) < n:
        frames.append(sim.step(action=actions[len(frames) % len(actions)]).frame)
    return frames


def _time(fn, reps: int) -> float:
    fn()  # warm-up (caches, lazy loads)
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=6, help="simulator frames per resolution")
    ap.add_argument("--no-foundation", action="store_true", help="skip the tiny foundation path")
    args = ap.parse_args(argv)

    from dsg_env.perception.oracle import OracleConfig, OracleDetector, OracleNoiseConfig
    from dsg_env.perception.text import TextEmbedder

    t0 = time.perf_counter()
    emb = TextEmbedder()
    emb.embed(["warm up"])
    load_s = time.perf_counter() - t0

    print("| oracle detector | frame | ms / frame | detections / frame |")
    print("|---|---|---|---|")
    res = {}
    for w, h in ((160, 120), (300, 300)):
        frames = _frames(w, h, args.frames)
        for name, noise in (("oracle", OracleNoiseConfig()), ("oracle-noisy", OracleNoiseConfig.noisy())):
            det = OracleDetector(OracleConfig(noise=noise), embedder=emb)
            n = [len(det.detect(f)) for f in frames]  # also warms the label cache
            s = _time(lambda det=det, frames=frames: [det.detect(f) for f in frames], 3) / len(frames)
            res[(name, w)] = s
            print(f"| {name} | {w}x{h} | {1e3 * s:.2f} | {np.mean(n):.1f} |")
    print(f"\nratio 300x300 / 160x120 (clean oracle): {res[('oracle', 300)] / res[('oracle', 160)]:.2f}\n")

    words = [f"object kind {i} {c}" for i, c in enumerate("abcdefghijklmnopqrstuvwxyz" * 4)]
    t = time.perf_counter()
    for wd in words[:32]:
        emb.embed([wd])
    single = (time.perf_counter() - t) / 32
    t = time.perf_counter()
    emb.embed(words[32:96])
    batched = (time.perf_counter() - t) / 64
    t = time.perf_counter()
    for _ in range(10):
        emb.embed(words[:96])
    hit = (time.perf_counter() - t) / 960
    print("| text embedding (all-MiniLM-L6-v2, CPU) | value |")
    print("|---|---|")
    print(f"| model load + first call | {load_s:.2f} s |")
    print(f"| new label, one per call | {1e3 * single:.2f} ms |")
    print(f"| new label, batch of 64 | {1e3 * batched:.2f} ms / label |")
    print(f"| cached label | {1e6 * hit:.1f} us / label |")
    print(f"| ratio one-per-call / batched | {single / batched:.1f} |\n")

    if not args.no_foundation:
        from dsg_env.perception.foundation import FoundationConfig, FoundationDetector
        from dsg_env.perception.tiny import build_tiny_models

        classes = ("CoffeeTable", "Mug", "Sofa", "Apple", "Bowl", "Plate", "Chair", "DiningTable", "Fridge")
        with tempfile.TemporaryDirectory() as tmp:
            paths = build_tiny_models(tmp, classes)
            det = FoundationDetector(FoundationConfig(classes=classes, device="cpu", **paths))
            t = time.perf_counter()
            det.load()
            print(f"tiny foundation load: {time.perf_counter() - t:.2f} s\n")
            print(
                "| foundation (tiny random models) | frame | ms / frame | GDINO | SAM | CLIP | detections |"
            )
            print("|---|---|---|---|---|---|---|")
            for w, h in ((160, 120), (300, 300)):
                frames = _frames(w, h, 3)
                det.detect(frames[0])
                tot, parts, n = 0.0, np.zeros(3), []
                for f in frames:
                    t = time.perf_counter()
                    n.append(len(det.detect(f)))
                    tot += time.perf_counter() - t
                    parts += [det.timings["detect"], det.timings["segment"], det.timings["embed"]]
                k = len(frames)
                print(
                    f"| foundation-tiny | {w}x{h} | {1e3 * tot / k:.0f} | {1e3 * parts[0] / k:.0f} | "
                    f"{1e3 * parts[1] / k:.0f} | {1e3 * parts[2] / k:.0f} | {np.mean(n):.1f} |"
                )
        print()

    print("| label a | label b | cosine ('{}') | cosine ('a photo of a {}') | same class at 0.75 |")
    print("|---|---|---|---|---|")
    photo = TextEmbedder(template="a photo of a {}")
    photo._model = emb.model
    for a, b in PAIRS:
        s = emb.similarity(a, b)
        print(f"| {a} | {b} | {s:.3f} | {photo.similarity(a, b):.3f} | {'yes' if s >= 0.75 else 'no'} |")


if __name__ == "__main__":
    main()
