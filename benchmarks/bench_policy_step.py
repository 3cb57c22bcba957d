"""Policy step benchmark (prints figures; not a test).

    python benchmarks/bench_policy_step.py                      # tiny default checkpoint, CPU
    python benchmarks/bench_policy_step.py --preset open --device cuda --dtype bfloat16   # random weights

For each mode (with the frame cache / without it, i.e. re-encoding all 32 window
frames every step) a fresh child process builds a PolicyRuntime, fills the
window, and times `step()` on 640x480 frames (resize included).  Peak RSS is
the child's ru_maxrss, so the two modes do not share a high-water mark.
Goals: cached p50 <= 30 ms on the 2-core CPU, speed-up >= 8x over re-encoding.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numpy as np

# Number of distinct synthetic frames cycled through (different content each step).
N_DISTINCT_FRAMES = 8
INSTRUCTION = "Find the tall woman with a brown ponytail in a red hoodie in the kitchen and follow her."


def _build_runtime(args, cache: bool):
    import torch

    from uesf_policy_node.runtime import PolicyRuntime

    if args.preset == "default":
        return PolicyRuntime.from_checkpoint(args.checkpoint, device=args.device, cache_frames=cache,
                                             num_threads=args.threads)
    # Random weights of the real sizes (no pretrained files needed); tiny tokenizer ids are valid ids.
    from uesf_policy_node.model.modeling_seekfollow import SeekFollowVLA
    from uesf_policy_node.model.presets import make_config
    from uesf_policy_node.model.tokenization import train_tiny_tokenizer

    cfg = make_config(args.preset, "dual-td", eos_token="[EOS]")
    torch.manual_seed(0)
    with torch.device(args.device):
        model = SeekFollowVLA(cfg)
    model = model.to(getattr(torch, args.dtype))
    tok = train_tiny_tokenizer(1024)
    return PolicyRuntime(model, tok, cfg, None, args.device, cache, args.threads)


def child(args, cache: bool) -> dict:
    import torch

    rt = _build_runtime(args, cache)
    w, h = args.frame_size
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(N_DISTINCT_FRAMES)]
    rt.reset(INSTRUCTION)
    sync = torch.cuda.synchronize if rt.device.startswith("cuda") else (lambda: None)
    # Warm-up also fills the window, so every timed step sees 32 frames.
    for i in range(max(args.warmup, rt.config.window)):
        rt.step(frames[i % N_DISTINCT_FRAMES])
    sync()
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    times = []
    for i in range(args.steps):
        t0 = time.perf_counter()
        rt.step(frames[i % N_DISTINCT_FRAMES])
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    out = {"mode": "cached" if cache else "uncached", "p50_ms": float(np.percentile(times, 50)),
           "p95_ms": float(np.percentile(times, 95)), "mean_ms": float(np.mean(times)),
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
           "rss_after_load_mb": rss_before, "threads": torch.get_num_threads(), "device": rt.device,
           "preset": rt.config.preset, "steps": args.steps}
    if rt.device.startswith("cuda"):
        out["gpu"] = torch.cuda.get_device_name()
        out["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", default=None, help="checkpoint dir (default: the shipped default)")
    p.add_argument("--preset", default="default", choices=["default", "tiny", "open", "paper"],
                   help="default = load --checkpoint; tiny/open/paper = random weights of that size")
    p.add_argument("--device", default="cpu")
    p.add_argument("--dtype", default="float32", choices=["float32", "bfloat16", "float16"])
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (the runtime's default is 1)")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--uncached-steps", type=int, default=30, help="steps for the slow no-cache mode")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--frame-size", type=lambda s: tuple(int(v) for v in s.split("x")), default=(640, 480),
                   help="camera frame WxH fed to step() (resized inside)")
    p.add_argument("--child", choices=["cached", "uncached"], help=argparse.SUPPRESS)
    p.add_argument("--json", default=None, help="also write the figures to this file")
    args = p.parse_args(argv)

    if args.child:
        print(json.dumps(child(args, args.child == "cached")))
        return 0

    results = {}
    for mode in ("cached", "uncached"):
        cmd = [sys.executable, os.path.abspath(__file__), "--child", mode, "--preset", args.preset, "--device",
               args.device, "--dtype", args.dtype, "--threads", str(args.threads), "--warmup", str(args.warmup),
               "--steps", str(args.steps if mode == "cached" else args.uncached_steps),
               "--frame-size", "x".join(map(str, args.frame_size))]
        if args.checkpoint:
            cmd += ["--checkpoint", args.checkpoint]
        res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if res.returncode != 0:
            print(res.stderr, file=sys.stderr)
            return res.returncode
        results[mode] = json.loads(res.stdout.strip().splitlines()[-1])

    c, u = results["cached"], results["uncached"]
    speedup = u["p50_ms"] / c["p50_ms"]
    where = c.get("gpu", f"CPU, {c['threads']} thread(s)")
    print(f"policy step, preset {c['preset']}, {where}, {args.frame_size[0]}x{args.frame_size[1]} frames, "
          f"window 32")
    print(f"{'mode':<10}{'p50 ms':>10}{'p95 ms':>10}{'mean ms':>10}{'peak RSS MB':>14}{'steps':>8}")
    for r in (c, u):
        print(f"{r['mode']:<10}{r['p50_ms']:>10.1f}{r['p95_ms']:>10.1f}{r['mean_ms']:>10.1f}"
              f"{r['peak_rss_mb']:>14.0f}{r['steps']:>8}")
    if "peak_gpu_mb" in c:
        print(f"peak GPU memory MB: cached {c['peak_gpu_mb']:.0f}, uncached {u['peak_gpu_mb']:.0f}")
    print(f"cache speed-up (p50): {speedup:.1f}x   goals: cached p50 <= 30 ms "
          f"({'met' if c['p50_ms'] <= 30 else 'NOT met'}), speed-up >= 8x ({'met' if speedup >= 8 else 'NOT met'})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cached": c, "uncached": u, "speedup_p50": speedup}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
