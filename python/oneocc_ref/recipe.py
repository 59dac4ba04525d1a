"""The synthetic dataset recipes: `oneocc sim` + `oneocc gt h3o|quadocc` for three splits.

    python -m oneocc_ref.recipe --oneocc target/release/oneocc --out data/h3o-syn [--scale small|full]
    python -m oneocc_ref.recipe --preset quadocc --oneocc target/release/oneocc --out data/quadocc-syn

Writes DIR/{train,val,heldout}/seq_%04d/ (the H3O layout of the README) and DIR/splits.json
(seeds, looks, sequences, frames, the commands and how long each took). The split mirrors
H3O's Homo / Heter protocol (docs/dataset.md):

- train:   seed 1001, day or dusk, clear       (Homo conditions)
- val:     seed 2002, day or dusk, clear       (unseen scenes, same conditions: within distribution)
- heldout: seed 3003, night, fog or rain       (unseen scenes and unseen looks: Heter)

Rendering is 1024x512 full-sphere ER (the GT needs the resolution; the network resizes to its
config's `er` size), GT at the native 64x64x8 only.

`--shard I/N` writes the sequences `k mod N = I` of each split (N machines, each its own shard,
then merged with `cp -r` or rsync: byte-identical to one unsharded run).

`--preset quadocc` writes DIR/{train,val,heldout}/sequences/%02d/ (the QuadOcc layout: the raw
PAL annulus, its unwrap, LiDAR scans, calibration, poses) with the LiDAR ground truth of
`oneocc gt quadocc` (Supplementary Sec. 4), and mirrors QuadOcc's day / night split:

- train:   seed 1001, day or dusk, clear
- val:     seed 2002, day or dusk, clear       (Homo)
- night:   seed 3003, night, clear             (unseen scenes at night: QuadOcc's night split)
- heldout: seed 3003, night, rain              (Heter: the same scenes at night in rain; the
  simulator's QuadOcc weather quota is all clear, so `--weather rain` is what makes it rain) Where the `oneocc` binary has no
`--time/--weather` options yet, the sequences get the simulator's default look quotas and
splits.json says so (`looks_forced: false`); re-run with `--only heldout` once it has them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

# preset -> name -> (seed, times, weathers, {scale: (sequences, frames)})
PRESETS = {
    "h3o": {
        "train": (1001, ["day", "dusk"], ["clear"], {"small": (2, 20), "full": (12, 60)}),
        "val": (2002, ["day", "dusk"], ["clear"], {"small": (1, 20), "full": (3, 40)}),
        "heldout": (3003, ["night"], ["fog", "rain"], {"small": (1, 20), "full": (4, 40)}),
    },
    "quadocc": {
        "train": (1001, ["day", "dusk"], ["clear"], {"small": (2, 20), "full": (12, 60)}),
        "val": (2002, ["day", "dusk"], ["clear"], {"small": (1, 20), "full": (3, 40)}),
        "night": (3003, ["night"], ["clear"], {"small": (1, 20), "full": (4, 40)}),
        "heldout": (3003, ["night"], ["rain"], {"small": (1, 20), "full": (4, 40)}),
    },
}
#: The rendered image size per preset (`--size`): H3O's full-sphere ER panorama, QuadOcc's
#: unwrap strip (the raw annulus keeps the simulator's default 1024 x 1024).
SIZES = {"h3o": "1024x512", "quadocc": "1440x240"}
GT_RES = "64"


def sim_has_looks(oneocc: str) -> bool:
    """Whether `oneocc sim` takes `--time` and `--weather`."""
    out = subprocess.run([oneocc, "sim", "--help"], capture_output=True, text=True)
    return "--time" in out.stdout and "--weather" in out.stdout


def shard_sequences(n: int, shard: tuple[int, int] | None) -> list[int]:
    """The sequence indices shard `(i, N)` writes: `k mod N = i` (all without a shard)."""
    i, m = shard or (0, 1)
    return list(range(i, n, m))


def sequence_dir(out: Path, name: str, k: int, preset: str) -> Path:
    return out / name / "sequences" / f"{k:02d}" if preset == "quadocc" else out / name / f"seq_{k:04d}"


def split_commands(oneocc: str, out: Path, name: str, scale: str, looks: bool,
                   preset: str = "h3o", shard: tuple[int, int] | None = None) -> list[list[str]]:
    """`oneocc sim` of the split (of its shard), then the ground truth: over the split root, or
    with a shard per sequence folder of the shard (other machines' sequences may share the root)."""
    seed, times, weathers, sizes = PRESETS[preset][name]
    seqs, frames = sizes[scale]
    sim = [oneocc, "sim", "--out", str(out / name), "--preset", preset,
           "--sequences", str(seqs), "--frames", str(frames), "--seed", str(seed), "--size", SIZES[preset]]
    if shard:
        sim += ["--shard", f"{shard[0]}/{shard[1]}"]
    if looks:
        sim += ["--time", ",".join(times), "--weather", ",".join(weathers)]
    roots = ([sequence_dir(out, name, k, preset) for k in shard_sequences(seqs, shard)] if shard
             else [out / name])
    if preset == "quadocc":
        gts = [[oneocc, "gt", "quadocc", "--data", str(r)] for r in roots]
    else:
        gts = [[oneocc, "gt", "h3o", "--data", str(r), "--res", GT_RES] for r in roots]
    return [sim, *gts]


def parse_shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not I/N") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"{text!r}: need 0 <= I < N")
    return i, n


def du(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def describe_split(root: Path, only: list[int] | None = None, preset: str = "h3o") -> dict:
    """Per-sequence look and frame counts, read back from what was written (`only`: those
    sequence indices)."""
    seqs = []
    quadocc = (root / "sequences").is_dir()
    dirs = (sorted(root.glob("sequences/*") if quadocc else root.glob("seq_*")) if only is None
            else [sequence_dir(root.parent, root.name, k, preset) for k in only])
    for seq in dirs:
        meta = json.loads((seq / "sequence_meta.json").read_text())
        seqs.append({
            "sequence": seq.name,
            "scene_id": meta.get("scene_id"),
            "frames": meta.get("frames"),
            "gt_frames": len(list((seq / ("labels" if quadocc else "occupancy_gt")).glob("*.npy"))),
            "time_of_day": meta.get("time_of_day"),
            "weather": (meta.get("weather") or {}).get("type"),
        })
    return {"sequences": seqs, "frames": sum(s["gt_frames"] for s in seqs),
            "bytes": sum(du(d) for d in dirs) if only is not None else du(root)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m oneocc_ref.recipe", description=__doc__.split("\n\n")[0])
    ap.add_argument("--oneocc", required=True, help="the oneocc binary")
    ap.add_argument("--out", required=True, type=Path, help="dataset root")
    ap.add_argument("--preset", choices=list(PRESETS), default="h3o")
    ap.add_argument("--scale", choices=["small", "full"], default="full")
    ap.add_argument("--only", action="append", choices=sorted({n for p in PRESETS.values() for n in p}),
                    help="regenerate only these splits of the preset (repeatable)")
    ap.add_argument("--drop-depth", action="store_true",
                    help="delete val's and heldout's depth/ after the GT (saves ~2 MB a frame; train keeps "
                         "its depth for the fog augmentation)")
    ap.add_argument("--shard", type=parse_shard, metavar="I/N",
                    help="write only shard I of N (zero-based) of every split: the sequences k with k mod N = I, "
                         "byte-identical to the unsharded run's, so N machines (or processes) writing into copies "
                         "of one root, merged with `cp -r` / rsync, give the whole dataset; the record goes to "
                         "splits.shard-I-of-N.json")
    ap.add_argument("--dry-run", action="store_true", help="print the commands only")
    args = ap.parse_args(argv)

    looks = sim_has_looks(args.oneocc)
    if not looks:
        print("note: this oneocc sim has no --time/--weather; the default look quotas are used "
              "(re-run `--only heldout` once it has them)", file=sys.stderr)
    names = args.only or list(PRESETS[args.preset])
    unknown = [n for n in names if n not in PRESETS[args.preset]]
    if unknown:
        ap.error(f"preset {args.preset} has no split {', '.join(unknown)}")
    args.out.mkdir(parents=True, exist_ok=True)
    splits_file = args.out / ("splits.json" if not args.shard else
                              f"splits.shard-{args.shard[0]}-of-{args.shard[1]}.json")
    record = json.loads(splits_file.read_text()) if splits_file.exists() else {}
    record.update({"preset": args.preset, "size": SIZES[args.preset], "gt_res": GT_RES, "scale": args.scale})
    record.setdefault("splits", {})
    t_all = time.time()
    for name in names:
        seed, times, weathers, sizes = PRESETS[args.preset][name]
        cmds = split_commands(args.oneocc, args.out, name, args.scale, looks, args.preset, args.shard)
        entry = {"seed": seed, "time": times, "weather": weathers, "looks_forced": looks,
                 "sequences_requested": sizes[args.scale][0], "frames_per_sequence": sizes[args.scale][1],
                 "commands": [" ".join(c) for c in cmds], "seconds": {}}
        own = shard_sequences(sizes[args.scale][0], args.shard) if args.shard else None
        if args.shard:
            entry["shard"] = list(args.shard)
        for cmd in cmds:
            print("+ " + " ".join(cmd), flush=True)
            if args.dry_run:
                continue
            if cmd[1] == "sim":
                # a stale split would mix old and new sequences (a shard clears only its own)
                stale = ([sequence_dir(args.out, name, k, args.preset) for k in own] if own is not None
                         else [args.out / name])
                for d in stale:
                    if d.exists():
                        shutil.rmtree(d)
            t0 = time.time()
            subprocess.run(cmd, check=True)
            entry["seconds"][cmd[1]] = round(entry["seconds"].get(cmd[1], 0.0) + time.time() - t0, 1)
        if args.dry_run:
            continue
        if args.drop_depth and name != "train" and args.preset == "h3o":
            for d in (args.out / name).glob("seq_*/depth"):
                shutil.rmtree(d)
        entry.update(describe_split(args.out / name, own, args.preset))
        record["splits"][name] = entry
        print(f"{name}: {entry['frames']} frames in {len(entry['sequences'])} sequences, "
              f"sim {entry['seconds'].get('sim')} s, gt {entry['seconds'].get('gt')} s, "
              f"{entry['bytes'] / 2**20:.0f} MiB", flush=True)
        splits_file.write_text(json.dumps(record, indent=2) + "\n")
    if not args.dry_run:
        print(f"recipe done in {time.time() - t_all:.0f} s; wrote {splits_file}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
