"""Write MODEL_CARD.md for a trained checkpoint from what the files say: its
config, training.json (command, data, steps, time), the gen_data cards of its
data, and the merged test-split results of `benchmarks/eval_heads.py`.

    python benchmarks/model_card.py --checkpoint runs/i5-dual-td --eval outputs/heads --name dual-td \\
        --out src/uesf_policy_node/uesf_policy_node/default_checkpoint/MODEL_CARD.md
    python benchmarks/model_card.py --checkpoint runs/sf/s1 --weights last ...   # its last weights

Nothing is typed in by hand: rerun it after retraining or re-evaluating.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from eval_heads import merged, table  # noqa: E402


def _data_lines(dirs: list[str]) -> list[str]:
    lines = []
    for d in dirs:
        card_path = Path(d) / "dataset.json"
        if not card_path.is_file():
            lines.append(f"  - `{d}`: (no dataset.json here)")
            continue
        card = json.loads(card_path.read_text())
        teachers = sorted({r.get("teacher", "expert") for r in card.get("runs", [])})
        groups = ", ".join(f"{g}: {v['episodes']} episodes, {'/'.join(teachers)} outcomes {v['outcomes']}"
                           for g, v in sorted(card.get("groups", {}).items()))
        lines.append(f"  - `{d}`: {card['episodes']} episodes, {card['samples']} samples "
                     f"({card['follow_samples']} following), {card['bytes'] / 2**20:.0f} MB, "
                     f"{card['image_size'][0]} px {'/'.join(card['codecs'])}, simulator code digest "
                     f"{', '.join(card.get('code_digests', ['(not recorded)']))}; {groups}")
    return lines


def card(checkpoint: Path, eval_dir: Path | None, name: str, notes: str = "", weights: str = "best") -> str:
    """The card of ``checkpoint`` (a train OUT directory): of its best weights (OUT itself) or of
    its last ones (``weights="last"``: OUT/last, the state of the step the run ended at)."""
    tr = json.loads((checkpoint / "training.json").read_text())
    st, hp = tr["state"], tr["hparams"]
    files = checkpoint
    if weights == "last":
        files = checkpoint / "last"
        st = {**st, **json.loads((files / "trainer_state.json").read_text())["state"]}
    cfg = json.loads((files / "config.json").read_text())
    sha = hashlib.sha256((files / "model.safetensors").read_bytes()).hexdigest()
    size = sum(p.stat().st_size for p in (files / n for n in ("config.json", "model.safetensors",
                                                               "tokenizer.json")) if p.is_file())
    epochs = st["samples_seen"] / max(tr["data"]["train"]["samples"], 1)
    which = ("(these weights)" if weights == "best" or st["best_step"] == st["step"] else
             f"(not these weights: these are the last, of step {st['step']}, `{checkpoint.name}/last`)")
    out = [
        f"# Model card: SeekFollow-VLA `{cfg['preset']}` {cfg['head']} (trained)",
        "",
        f"- Weights: `model.safetensors`, sha256 `{sha}`; checkpoint {size / 2**20:.1f} MB "
        f"(config.json, model.safetensors, tokenizer.json).",
        f"- Model: preset `{cfg['preset']}` (towers, projector, backbone and heads trained from random "
        f"initialisation; no pretrained weights), head `{cfg['head']}`, window {cfg['window']} frames at "
        f"{cfg['image_size']} px, {cfg['num_waypoints']} waypoints at dt {cfg['dt']} s.",
        f"- Trained with: `ros2 run uesf_policy_node {tr['command']}`",
        f"- Optimiser steps: {st['step']} of a {tr['steps_total']}-step schedule, stopped by "
        f"`{st['stopped']}`; best validation loss {st['best_val']:.4f} at step {st['best_step']} "
        f"{which}; {st['samples_seen']} windows seen = {epochs:.2f} epochs; "
        f"{st['train_seconds'] / 60:.0f} min of training on {tr['device']} "
        f"(world size {tr['world_size']}, bf16 {tr['amp_bf16']}), finished {tr.get('finished_utc', '?')}.",
        f"- Hyper-parameters (`{tr['hparams_preset']}`): " + ", ".join(f"{k} {v}" for k, v in hp.items()) + ".",
        *([f"- Vision: the towers were pretrained on single frames against the simulator's labels "
           f"(`python -m uesf_policy_node.training.perception`), then frozen; the policy trained on their cached "
           f"tokens "
           f"(encoder hash `{tr.get('encoder_hash')}`); auxiliary target heads "
           f"{'on, weight ' + str(tr.get('aux_weight')) if tr.get('aux_heads') else 'off'}."]
          if tr.get("freeze_vision") else []),
        "- Training data (rollouts from `ros2 run uesf_sim_bridge gen_data`; who drove is in each run of its card):",
        *_data_lines(tr["data"]["train"]["directories"]),
        "- Validation data:",
        *(_data_lines(tr["data"]["val"]["directories"]) if tr["data"].get("val") else ["  none"]),
    ]
    if eval_dir is not None:
        rows = {k: v for k, v in merged(eval_dir).items() if k[1] == name}
        out += ["", f"## Test split (unseen scenes), in-process `bench`, this checkpoint ({name})", "",
                table(rows, [name]) if rows else "(no results in " + str(eval_dir) + ")", "",
                "TSR, CR, FR, SPL as ../shared/spec/task-and-metrics.md; "
                "the first n test episodes (test-SETTING-0000 on); "
                "the interval is Wilson's 95% for TSR. Regenerate: `python benchmarks/eval_heads.py "
                f"--policy {name}=CHECKPOINT --out DIR` (docs/results.md)."]
    if notes:
        out += ["", notes.strip()]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="model_card", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="a train OUT directory (with training.json)")
    p.add_argument("--eval", type=Path, help="eval_heads output directory")
    p.add_argument("--name", default="dual-td", help="the policy's name in the eval results")
    p.add_argument("--notes", type=Path, help="markdown appended as is (limitations, intended use)")
    p.add_argument("--weights", choices=("best", "last"), default="best",
                   help="the card of the best weights (CHECKPOINT) or of the last ones (CHECKPOINT/last)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if not (args.checkpoint / "training.json").is_file():
        p.error(f"{args.checkpoint} has no training.json: not a train output directory")
    if args.weights == "last" and not (args.checkpoint / "last" / "trainer_state.json").is_file():
        p.error(f"{args.checkpoint}/last has no trainer_state.json: no last weights to describe")
    text = card(args.checkpoint, args.eval, args.name,
                args.notes.read_text(encoding="utf-8") if args.notes else "", weights=args.weights)
    args.out.write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
