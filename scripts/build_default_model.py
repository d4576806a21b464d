"""Build the shipped default model: fixed-seed campaign, training, gprwarn/data/default_model.json.

    python scripts/build_default_model.py --jobs 2
    python scripts/build_default_model.py --jobs 2 --untracked   # default_model_untracked.json

``--untracked`` trains the model of sites without block identities on the same
campaign with its identities removed (``synth.untracked``, copies kept in
``build/campaigns/train-untracked``), its operating point allowing no alarm on the
training epochs labelled stable (:data:`UNTRACKED_FALSE_ALARM_TARGET`).

The campaign is resumable (``--campaign`` keeps it; a rerun simulates only
what is missing), so a rebuild after a change of the inputs or labels costs
the training only. Prints the time of each step and what loading the model
adds to an ingest (measured in fresh interpreters, after the imports ingest
itself needs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: The default model's campaign: fixed seed, training bins of every parameter range.
CAMPAIGN = {
    "sequences": 128,
    "seed": 2026,
    "blasts": 10,
    "quiet_fraction": 0.375,
    "quiet_epochs": 20,
    "split": "train",
}

#: Seed of the training campaign's untracked copies (the held-out copies use
#: ``evaluate.UNTRACKED_SEED``).
TRAIN_UNTRACKED_SEED = 21
#: False alarms the untracked model's operating point allows on the training campaign's
#: stable epochs: none, issue #20's target for quiet untracked sites, which have neither a
#: movement key nor a displacement alarm to weigh a topology alarm against. Chosen after
#: the first trial at the tracked model's 1 % had alarmed one held-out quiet epoch; 0 %
#: alarms the same one (docs/EVALUATION.md, "Without block identities").
UNTRACKED_FALSE_ALARM_TARGET = 0.0

_LOAD_PROBE = """
import sys, time
import gprwarn.site.ingest, gprwarn.store, gprwarn.core
from gprwarn.topology import barcodes, features
t = time.perf_counter()
from gprwarn.learn.rule import load_rule
load_rule(sys.argv[1])
print((time.perf_counter() - t) * 1e3)
"""


#: Fresh interpreters the load cost is measured in, each way.
LOAD_RUNS = 9


def load_cost_ms(path: Path, cached_bytecode: bool, runs: int = LOAD_RUNS) -> list[float]:
    """Milliseconds ``load_rule`` adds in fresh interpreters that have ingest's imports.

    ``load_rule`` imports the learned rule's modules, reads and verifies the
    file and builds the predictor: everything a model adds before the first
    epoch is evaluated. Returns every run's figure, sorted.
    """
    env = dict(os.environ)
    if cached_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = str(ROOT / "build" / "pycache")
    else:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env.pop("PYTHONPYCACHEPREFIX", None)
    out = []
    for _ in range(runs):
        done = subprocess.run(
            [sys.executable, "-c", _LOAD_PROBE, str(path)],
            env=env,
            check=True,
            capture_output=True,
            text=True,
        )
        out.append(float(done.stdout.strip()))
    return sorted(out)


def _spread(ms: list[float]) -> str:
    return f"median {ms[len(ms) // 2]:.1f} ms, max {ms[-1]:.1f} ms over {len(ms)} runs"


def main() -> None:
    sys.path.insert(0, str(ROOT / "scripts"))
    # The evaluation's own campaign and scoring steps.
    from evaluate import scored, simulated, untracked_files

    from gprwarn.learn.inputs import INPUT_VERSION
    from gprwarn.learn.model import FALSE_ALARM_TARGET, save_learned_model, train
    from gprwarn.learn.rule import default_model_path
    from synth.campaign import plan

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, default=ROOT / "build" / "campaigns" / "train")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="simulate and score the campaign on dask.distributed: a scheduler's address "
        "(tcp://host:8786) or 'local' (docs/CLUSTER.md)",
    )
    parser.add_argument(
        "--untracked",
        action="store_true",
        help="train on the campaign without block identities: the model of untracked sites",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="the model file (default gprwarn/data/default_model.json, or "
        "default_model_untracked.json with --untracked)",
    )
    parser.add_argument(
        "--input-version",
        type=int,
        default=INPUT_VERSION,
        help="the inputs (gprwarn.learn.inputs.INPUT_SETS); 2 for the candidate that "
        "reads the movement channel too (build/models/inputs_v2.json, docs/EVALUATION.md)",
    )
    args = parser.parse_args()
    if args.out is None:
        args.out = default_model_path("none" if args.untracked else "tracked")

    start = time.perf_counter()
    specs = plan(**CAMPAIGN)
    simulated(specs, args.campaign, args.jobs, args.scheduler)
    t_campaign = time.perf_counter() - start

    start = time.perf_counter()
    files = [str(args.campaign / f"{s.name}.nc") for s in specs]
    target = FALSE_ALARM_TARGET
    if args.untracked:
        files = untracked_files(
            args.campaign,
            args.campaign.parent / f"{args.campaign.name}-untracked",
            TRAIN_UNTRACKED_SEED,
        )
        target = UNTRACKED_FALSE_ALARM_TARGET
    sequences = scored(files, args.jobs, args.scheduler)
    t_features = time.perf_counter() - start
    start = time.perf_counter()
    model = train(
        sequences, name="model", input_version=args.input_version, false_alarm_target=target
    )
    t_train = time.perf_counter() - start
    model.info["campaign"] = dict(CAMPAIGN)
    prov = args.campaign / "provenance.json"
    if prov.is_file():
        model.info["campaign_provenance"] = json.loads(prov.read_text())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    save_learned_model(model, args.out)

    print(f"campaign: {len(specs)} sequences in {args.campaign} ({t_campaign:.0f} s this run)")
    print(f"ingest (region, noise band, barcodes) of the campaign: {t_features:.1f} s")
    print(f"training (grouped and LOO selection, refit, operating point): {t_train:.1f} s")
    print(f"model: {model.info}")
    print(f"wrote {args.out} ({args.out.stat().st_size / 1024:.0f} KiB)")
    print(
        f"build: {t_campaign + t_features + t_train:.0f} s (campaign as simulated this run, "
        "ingest and training)"
    )
    print(
        "loading it adds to an ingest: "
        f"{_spread(load_cost_ms(args.out, cached_bytecode=True))} with cached bytecode "
        f"(an installed package); {_spread(load_cost_ms(args.out, cached_bytecode=False))} "
        "compiling the modules (PYTHONDONTWRITEBYTECODE=1)"
    )


if __name__ == "__main__":
    main()
