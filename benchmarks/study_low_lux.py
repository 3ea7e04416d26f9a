"""Does fusion help under bad light? Table IV on the synthetic world, over seeds.

Synthesise a mini-TOMD (its camera is :mod:`tomd_datasets.synth._camera`, the
ZED X model), convert it, train every Table IV row (and the diagnostics) for
several seeds, and report the test IoU per illumination level as mean ± sd,
beside the paper's numbers. Every level is scored on the same number of
frames: the first ``n`` of ``test_low``, ``test_medium`` and ``test_high``,
with ``n`` the smallest of the three; "overall" pools those ``3n`` frames.

Diagnostics:
- each two-input model is scored a second time with Input 2 taken from another
  frame of the batch (``in2 shuffled``): if its IoU does not drop, the model
  does not use its second input;
- ``*_catf2`` rows (when the model zoo has them): the DCM variant that also
  concatenates F2 into the bottleneck.

The study is resumable: each row × seed is written to ``--results`` as soon as
it finishes, and a rerun skips what is there (``--rows`` / ``--seeds`` run a
part). The results file records the world, the training settings and the
camera model; a rerun with other settings refuses to mix them (``--fresh``
starts over).

    python benchmarks/study_low_lux.py                       # everything, seeds 0,1,2
    python benchmarks/study_low_lux.py --rows dmf_none_rgb_rgb --seeds 0,1,2
    python benchmarks/study_low_lux.py --table               # print the table only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

TABLE_IV_ROWS = (
    "dmf_none_rgb_rgb",
    "dmf_none_ds_ds",
    "dmf_none_dd_dd",
    "dmf_early_rgds_rgds",
    "dmf_early_rgdd_rgdd",
    "dmf_cross_rgb_ds",
    "dmf_cross_rgb_dd",
    "dmf_mixed_rgb_rgds",
    "dmf_mixed_rgb_rgdd",
)
DIAGNOSTIC_ROWS = ("dmf_cross_rgb_dd_catf2", "dmf_mixed_rgb_rgdd_catf2")
LEVELS = ("low", "medium", "high", "overall")
HERE = Path(__file__).resolve().parent
DEFAULT_RESULTS = HERE / "results" / "study_low_lux.json"
DEFAULT_WORK = HERE / "out" / "study_low_lux"


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    from tomd_datasets.dataset.schema import FORMAT_VERSION
    from tomd_datasets.synth import world

    return {
        "dataset_format": FORMAT_VERSION,
        "world": {
            "seed": args.world_seed,
            "sequences": args.sequences,
            "duration_s": args.duration,
            "lidar_beams": args.beams,
        },
        "training": {
            "size": args.size,
            "epochs": args.epochs,
            "batch_size": 8,
            "lr": 0.01,
            "tiny": True,
        },
        "camera": _jsonable(dataclasses.asdict(world.ZED_X)),
    }


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _world(work: Path, args: argparse.Namespace) -> Path:
    """The converted world under ``work`` (made once, reused while the settings match)."""
    from tomd_datasets.dataset import ConvertOptions, convert
    from tomd_datasets.synth.world import SynthConfig
    from tomd_datasets.synth.writers import SynthOptions, write_synth

    stamp = work / "world.json"
    want = json.dumps({k: v for k, v in _settings(args).items() if k != "training"}, sort_keys=True)
    repo = work / "tomd"
    if stamp.is_file() and stamp.read_text() == want and (repo / "tomd_info.json").is_file():
        return repo
    cfg = dataclasses.replace(
        SynthConfig(seed=args.world_seed),
        sequences=args.sequences,
        duration_s=args.duration,
        lidar_beams=args.beams,
    ).validated()
    t0 = time.perf_counter()
    write_synth(work, cfg, SynthOptions(formats=("bag",), overwrite=True), progress=True)
    convert([work / "bags"], repo, ConvertOptions(configs=("annotated",), overwrite=True))
    stamp.write_text(want)
    print(f"world: {args.sequences} x {args.duration:g} s ({time.perf_counter() - t0:.0f} s)")
    return repo


def _balanced_n(repo: Path) -> int:
    import datasets

    sizes = []
    for level in ("low", "medium", "high"):
        ds = datasets.load_dataset(str(repo), "annotated", split=f"test_{level}")
        sizes.append(len(ds))
    return min(sizes)


def _score(model: Any, repo: Path, n: int, size: tuple[int, int]) -> dict[str, float]:
    """IoU (%) per level on the first ``n`` frames of each test_<level>, and pooled."""
    from model_zoo.benchmark import evaluate_model

    out: dict[str, float] = {}
    tp = fp = fn = 0
    for level in ("low", "medium", "high"):
        res = evaluate_model(
            model, str(repo), split=f"test_{level}", input_size=size, limit=n, progress=False
        )
        o = res["overall"]
        out[level] = 100 * float(o["iou"])
        c = o.get("confusion") or {}
        tp, fp, fn = tp + int(c.get("tp", 0)), fp + int(c.get("fp", 0)), fn + int(c.get("fn", 0))
    out["overall"] = 100 * tp / (tp + fp + fn) if tp + fp + fn else float("nan")
    return out


def _shuffle_input2(model: Any) -> None:
    """From now on, Input 2 of each sample comes from the next sample of the batch."""
    import torch

    inner = model.forward_features

    def shuffled(inputs: Any) -> Any:
        moved = dict(inputs)
        moved[model.input2] = torch.roll(inputs[model.input2], 1, dims=0)
        return inner(moved)

    model.forward_features = shuffled


def _override_camera(pairs: list[str]) -> None:
    """Replace the synthetic world's camera by ZED_X with ``FIELD=VALUE`` overrides."""
    import tomd_datasets.synth.world as world

    changes: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(world.ZED_X)}
    for pair in pairs:
        name, _, value = pair.partition("=")
        if name not in fields:
            raise SystemExit(f"--camera {pair}: no field {name!r}; fields: {', '.join(fields)}")
        changes[name] = None if value.lower() == "none" else json.loads(value)
    if changes:
        # The synth's worker processes fork from this one, so they see the new camera.
        world.ZED_X = dataclasses.replace(world.ZED_X, **changes)


def _load(path: Path) -> dict[str, Any]:
    if path.is_file():
        data: dict[str, Any] = json.loads(path.read_text())
        return data
    return {}


def _save(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _cell(values: list[float]) -> str:
    v = [x for x in values if not math.isnan(x)]
    if not v:
        return "–"
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{statistics.fmean(v):.1f} ± {sd:.1f}"


def table(data: dict[str, Any]) -> str:
    """The study's Markdown table: ours (mean ± sd over seeds) beside the paper's."""
    from model_zoo import get_model_spec, list_models

    runs: dict[str, Any] = data.get("runs", {})
    rows: dict[str, list[dict[str, Any]]] = {}
    for key, run in runs.items():
        rows.setdefault(key.rsplit("/", 1)[0], []).append(run)
    known = set(list_models())
    lines = [
        f"Test IoU (%), mean ± sd over seeds; {data.get('frames_per_level', '?')} test frames "
        "per illumination level. Paper: Table IV.",
        "",
        "| model | seeds | low | medium | high | overall | low − medium | paper low | paper medium | paper high |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = [r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r in rows] + sorted(
        r for r in rows if r not in TABLE_IV_ROWS + DIAGNOSTIC_ROWS
    )
    for name in order:
        rs = rows[name]
        paper = get_model_spec(name).paper if name in known else {}
        drop = [r["iou"]["low"] - r["iou"]["medium"] for r in rs]
        cells = [_cell([r["iou"][k] for r in rs]) for k in LEVELS]
        pap = [f"{paper[k]['iou']:.2f}" if k in paper else "–" for k in ("low", "medium", "high")]
        lines.append(f"| {name} | {len(rs)} | " + " | ".join([*cells, _cell(drop), *pap]) + " |")
        sh = [r["shuffled"] for r in rs if r.get("shuffled")]
        if sh:
            cells = [_cell([r[k] for r in sh]) for k in LEVELS]
            lines.append(f"| ↳ in2 shuffled | {len(sh)} | " + " | ".join(cells) + " | | | | |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", help="comma-separated models (default: Table IV + diagnostics)")
    ap.add_argument("--seeds", default="0,1,2", help="training seeds (default 0,1,2)")
    ap.add_argument("--world-seed", type=int, default=0, help="world seed (default 0)")
    ap.add_argument("--sequences", type=int, default=6, help="default 6 (two per light regime)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per sequence")
    ap.add_argument("--beams", type=int, default=32, help="LiDAR beams (default 32, as the demo)")
    ap.add_argument("--epochs", type=int, default=10, help="default 10 (as the demo)")
    ap.add_argument("--size", default="160x96", help="training resolution WxH (as the demo)")
    ap.add_argument("--results", type=Path, default=DEFAULT_RESULTS, help="results JSON")
    ap.add_argument("--work", type=Path, default=DEFAULT_WORK, help="world and runs live here")
    ap.add_argument(
        "--camera",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a field of the camera model (calibration runs; recorded in the results)",
    )
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    ap.add_argument("--fresh", action="store_true", help="discard results made with other settings")
    ap.add_argument("--table", action="store_true", help="print the table of --results and stop")
    args = ap.parse_args()

    import datasets
    import torch

    from model_zoo import list_models
    from model_zoo.benchmark import TrainConfig, train

    datasets.disable_progress_bars()
    if args.threads:
        # On a shared machine, OpenMP threads spin-waiting for a busy core can
        # make each step tens of times slower: one thread per process is faster.
        torch.set_num_threads(args.threads)
    _override_camera(args.camera)
    data = _load(args.results)
    if args.table:
        print(table(data))
        return 0
    settings = _settings(args)
    if data and data.get("settings") != settings:
        if not args.fresh:
            print(
                f"{args.results}: made with other settings (world, training or camera); "
                "rerun with --fresh to start over, or --results NEW.json",
                file=sys.stderr,
            )
            return 2
        data = {}
    data["settings"] = settings
    known = set(list_models())
    rows = (
        [r.strip() for r in args.rows.split(",") if r.strip()]
        if args.rows
        else [r for r in (*TABLE_IV_ROWS, *DIAGNOSTIC_ROWS) if r in known]
    )
    unknown = [r for r in rows if r not in known]
    if unknown:
        print(f"unknown models: {', '.join(unknown)}", file=sys.stderr)
        return 2
    seeds = [int(s) for s in args.seeds.split(",")]
    w, h = (int(v) for v in args.size.lower().split("x"))
    args.work.mkdir(parents=True, exist_ok=True)
    repo = _world(args.work, args)
    n = _balanced_n(repo)
    data["frames_per_level"] = n
    runs = data.setdefault("runs", {})
    for name in rows:
        for seed in seeds:
            key = f"{name}/{seed}"
            if key in runs:
                continue
            t1 = time.perf_counter()
            out = args.work / "runs" / f"{name}-{seed}"
            run = train(
                TrainConfig(
                    model=name,
                    data=str(repo),
                    out=out,
                    resume=(out / "checkpoints" / "last.pt").is_file(),
                    size=(w, h),
                    tiny=True,
                    epochs=args.epochs,
                    batch_size=8,
                    lr=0.01,
                    seed=seed,
                    progress=False,
                )
            )
            rec: dict[str, Any] = {"iou": _score(run.model, repo, n, (w, h))}
            if getattr(run.model, "input2", None) not in (None, run.model.input1):
                _shuffle_input2(run.model)
                rec["shuffled"] = _score(run.model, repo, n, (w, h))
            rec["seconds"] = round(time.perf_counter() - t1, 1)
            runs[key] = rec
            _save(args.results, data)
            print(
                f"{key}: "
                + ", ".join(f"{k} {rec['iou'][k]:.1f}" for k in LEVELS)
                + f" ({rec['seconds']:.0f} s)",
                flush=True,
            )
    print()
    print(table(data))
    return 0


if __name__ == "__main__":
    sys.exit(main())
