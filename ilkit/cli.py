"""The `ilkit` command line. Start-up stays lazy: nothing heavy (torch, LeRobot, simulators) is imported
until a subcommand runs."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import NoReturn

from ilkit import __version__

from ilkit.collectors.simulators import SCENARIO_NAMES

DRIVING_SCENARIOS = tuple(n for n in SCENARIO_NAMES if n != "drone-construction")


def _quiet_environment() -> None:
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


def fail(message: str, code: int = 2) -> NoReturn:
    """Exit with `error: message` on stderr and no traceback (2: bad input or dataset, 1: failed operation)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def resolve_dataset(root: str | None, repo_id: str | None, default_name: str | None = None) -> tuple[Path, str]:
    """(root, repo_id) from --root and/or --repo-id, defaulting to LeRobot's HF_LEROBOT_HOME/<repo_id>."""
    if root is None and repo_id is None:
        if default_name is None:
            raise SystemExit("error: give --root DIR or --repo-id local/NAME")
        repo_id = f"local/{default_name}"
    if root is None:
        from lerobot.utils.constants import HF_LEROBOT_HOME

        return Path(HF_LEROBOT_HOME) / repo_id, repo_id
    root_path = Path(root).expanduser().resolve()
    return root_path, repo_id or f"local/{root_path.name}"


def dataset_arg(value: str) -> tuple[Path, str]:
    """A dataset given as a folder or as a repo id under HF_LEROBOT_HOME (or the worker shards it awaits)."""
    from ilkit.datasets.writer import shards_dir

    path = Path(value).expanduser()
    if path.exists() or shards_dir(path.resolve()).exists():
        return resolve_dataset(str(path), None)
    if "/" in value and not value.startswith((".", "/")):
        root, repo_id = resolve_dataset(None, value)
        if root.exists() or shards_dir(root).exists():
            return root, repo_id
    fail(f"no dataset at {value!r} (not a folder, nor a repo id under HF_LEROBOT_HOME)")


def parse_overrides(items: list[str]) -> dict:
    """`KEY=VALUE` pairs (VALUE parsed as JSON when it parses, else kept as a string)."""
    import json

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SystemExit(f"error: --set expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def cmd_collect(args: argparse.Namespace) -> int:
    from ilkit.collectors.collect import CollectRequest, collect

    from ilkit.collectors.simulators import UnknownScenarioError, simulator

    scenarios = [s.strip() for s in args.env.split(",") if s.strip()]
    try:
        simulator(scenarios)
    except UnknownScenarioError as e:
        raise SystemExit(f"error: {e} (comma-separate several)")
    if args.episodes < 1 or args.workers < 1:
        raise SystemExit("error: --episodes and --workers must be >= 1")
    root, repo_id = resolve_dataset(args.root, args.repo_id, default_name=f"ilkit-{'-'.join(scenarios)}")
    try:
        report = collect(CollectRequest(scenarios, args.episodes, root, repo_id, args.workers,
                                        images=not args.no_images, resume=args.resume, seed=args.seed,
                                        config=parse_overrides(args.set)))
    except (FileExistsError, ValueError) as e:
        raise SystemExit(f"error: {e}")
    except KeyboardInterrupt:
        from ilkit.datasets.writer import read_episode_log

        print(f"\ninterrupted: {len(read_episode_log(root))} completed episodes kept in {root}; "
              "continue with --resume", file=sys.stderr)
        return 130
    print(report.summary())
    print(f"dataset: {root}  (repo id {repo_id})")
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from ilkit.datasets.info import DatasetError, describe

    root, repo_id = dataset_arg(args.dataset)
    try:
        print(describe(root, repo_id))
    except DatasetError as e:
        fail(str(e))
    return 0


def cmd_viz(args: argparse.Namespace) -> int:
    from ilkit.datasets.info import DatasetError
    from ilkit.eval.rerun_viz import ViewerError, log_episode

    root, repo_id = dataset_arg(args.dataset)
    save = Path(args.save).expanduser() if args.save else None
    try:
        log_episode(root, repo_id, args.episode, save=save)
    except DatasetError as e:
        fail(str(e))
    except ViewerError as e:
        fail(f"cannot start the Rerun viewer: {e}; pass --save FILE.rrd and open it with `rerun FILE.rrd`", 1)
    if save is not None:
        print(f"wrote {save}  (open with: rerun {save})")
    return 0


def cmd_push(args: argparse.Namespace) -> int:
    from ilkit.datasets.hub import PushError, push
    from ilkit.datasets.info import DatasetError

    root, _ = dataset_arg(args.dataset)
    try:
        url = push(root, args.repo_id, private=args.private)
    except DatasetError as e:
        fail(str(e))
    except PushError as e:
        fail(str(e), 1)
    print(f"pushed {root} to {url}")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from ilkit.eval.evaluate import EvalRequest, run_eval
    from ilkit.eval.policies import CheckpointError, FeatureMismatchError

    if args.env is None and args.dataset is None:
        fail(f"give --env ({', '.join(DRIVING_SCENARIOS)}) or --dataset ROOT")
    if args.env == "drone-construction":
        fail("ilkit eval drives the highway-env scenarios; the drone is evaluated by `ilkit bench drone` "
             "(and stock lerobot-eval --env.type=ilkit_drone)")
    if args.env is not None and args.env not in DRIVING_SCENARIOS:
        fail(f"unknown scenario {args.env!r}; choose from: {', '.join(DRIVING_SCENARIOS)}")
    if args.episodes is not None and args.episodes < 1:
        fail("--episodes must be >= 1")
    if not args.policy_path and not args.expert_row:
        fail("nothing to evaluate: give --policy-path CKPT [CKPT ...] and/or --expert-row")
    request = EvalRequest(args.env, Path(args.output).expanduser(), list(args.policy_path),
                          args.episodes if args.dataset or args.episodes else 10, args.seed,
                          dataset_arg(args.dataset) if args.dataset else None, args.expert_row, args.device,
                          parse_overrides(args.set), comfort_smoothing=args.comfort_smoothing)
    try:
        result = run_eval(request)
    except (CheckpointError, FeatureMismatchError, ValueError) as e:
        fail(str(e))
    print((request.output / "results.md").read_text())
    print(f"wrote {request.output}/{{metrics.json, results.md, trajectories.png, metrics.png, rollouts.rrd}} "
          f"({len(result['scenes'])} scenes)")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from ilkit.policies.train import POLICY_TYPES, TrainError, train

    if args.policy not in POLICY_TYPES:
        fail(f"unknown policy {args.policy!r}; choose from: {', '.join(POLICY_TYPES)}")
    if args.steps < 1 or args.batch_size < 1:
        fail("--steps and --batch-size must be >= 1")
    root, repo_id = dataset_arg(args.dataset)
    try:
        last = train(args.policy, root, repo_id, args.steps, Path(args.output).expanduser().resolve(),
                     seed=args.seed, batch_size=args.batch_size, resume=args.resume, loader=args.loader,
                     save_freq=args.save_freq, device=args.device, policy_overrides=parse_overrides(args.set))
    except TrainError as e:
        fail(str(e))
    print(f"policy: {last}  ({count_parameters(last):,} parameters)")
    return 0


def cmd_dagger(args: argparse.Namespace) -> int:
    from ilkit.collectors.simulators import UnknownScenarioError, simulator
    from ilkit.policies.dagger import DaggerRequest, dagger
    from ilkit.policies.train import POLICY_TYPES, TrainError

    scenarios = [s.strip() for s in args.env.split(",") if s.strip()]
    try:
        simulator(scenarios)
    except UnknownScenarioError as e:
        fail(str(e))
    if args.policy not in POLICY_TYPES:
        fail(f"unknown policy {args.policy!r}; choose from: {', '.join(POLICY_TYPES)}")
    request = DaggerRequest(scenarios, args.policy, Path(args.output).expanduser().resolve(), args.iterations,
                            args.expert_episodes, args.episodes_per_iteration, args.steps, args.seed,
                            args.batch_size, args.workers, images=args.images,
                            config=parse_overrides(args.env_set), policy_overrides=parse_overrides(args.set))
    try:
        checkpoints = dagger(request)
    except (TrainError, ValueError) as e:
        fail(str(e))
    except KeyboardInterrupt:
        print(f"\ninterrupted: completed episodes and iterations are kept in {request.output}; "
              "rerun the same command to continue", file=sys.stderr)
        return 130
    for k, ckpt in enumerate(checkpoints):
        print(f"iteration {k}: {ckpt}")
    print(f"dataset: {request.output / 'dataset'}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    output = Path(args.output).expanduser().resolve()
    if args.set and args.name != "drone":
        fail("--set applies to the drone bench only (ccil ablations: --ablations)")
    if args.name == "drone":
        from ilkit.bench.drone import DroneBenchRequest, run_drone_bench
        from ilkit.policies.train import TrainError

        if args.workers < 1:
            fail("--workers must be >= 1")
        try:
            run_drone_bench(DroneBenchRequest(output, args.size, args.workers, args.seed,
                                              policy=parse_overrides(args.set)))
        except (TrainError, ValueError) as e:
            fail(str(e))
        print((output / "drone_tables.md").read_text())
        print(f"wrote {output}/{{drone_tables.md, drone_results.json, min_clearance.png, eval.json, expert/, runs/, dagger/}}")
        return 0
    if args.name == "ccil-toy":
        from ilkit.bench.ccil_toy import run_toy

        try:
            run_toy(output, inits=args.inits, steps=args.steps if args.steps is not None else 10_000, seed=args.seed)
        except ValueError as e:
            fail(str(e))
        print((output / "toy_results.md").read_text())
        print(f"wrote {output}/{{fig6.png, toy_results.json, toy_results.md}}")
        return 0
    from ilkit.bench.ccil import SIZES, BenchRequest, run_bench
    from ilkit.policies.train import TrainError

    if args.size not in SIZES:
        fail(f"unknown --size {args.size!r}; choose from: {', '.join(SIZES)}")
    try:
        ablations = None
        if args.ablations is not None:
            from ilkit.bench.ccil import ABLATIONS

            ablations = tuple(ABLATIONS) if args.ablations == "all" else \
                tuple(r.strip() for r in args.ablations.split(",") if r.strip())
        if args.workers < 1:
            fail("--workers must be >= 1")
        run_bench(BenchRequest(output, args.size, dataset_arg(args.dataset) if args.dataset else None, args.device,
                               ablations=ablations, workers=args.workers))
    except (TrainError, ValueError) as e:
        fail(str(e))
    print((output / "ccil_tables.md").read_text())
    print(f"wrote {output}/{{ccil_tables.md, ccil_results.json, eval-*/, runs/}}")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    from ilkit.datasets.mcap.config import McapInputError, load_config
    from ilkit.datasets.mcap.importer import import_mcap

    if args.workers < 1:
        fail("--workers must be >= 1")
    root, repo_id = resolve_dataset(args.root, args.repo_id)
    try:
        report = import_mcap(Path(args.source).expanduser(), load_config(Path(args.config).expanduser()), root,
                             repo_id, workers=args.workers, skip_bad=args.skip_bad)
    except McapInputError as e:
        fail(str(e))
    except KeyboardInterrupt:
        print(f"\ninterrupted: nothing written to {root}", file=sys.stderr)
        return 130
    print(report.summary())
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from ilkit.datasets.info import DatasetError
    from ilkit.datasets.mcap.exporter import export_mcap

    root, repo_id = dataset_arg(args.dataset)
    try:
        written = export_mcap(root, repo_id, args.episode, Path(args.output).expanduser())
    except (DatasetError, ValueError) as e:
        fail(str(e))
    except OSError as e:
        fail(f"cannot write {args.output}: {e}", 1)
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def count_parameters(checkpoint: Path) -> int:
    """Number of parameters in a checkpoint's model.safetensors (read from the header only)."""
    import json
    import math
    import struct

    with open(checkpoint / "model.safetensors", "rb") as f:
        header = json.loads(f.read(struct.unpack("<Q", f.read(8))[0]))
    return sum(math.prod(v["shape"]) for k, v in header.items() if k != "__metadata__")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ilkit", description="Dataset-centric offline imitation learning on LeRobot.")
    p.add_argument("--version", action="version", version=f"ilkit {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("collect", help="run a privileged expert in a simulator and write a LeRobot v3 dataset")
    c.add_argument("--env", required=True, help=f"scenario(s), comma-separated: {', '.join(SCENARIO_NAMES)}")
    c.add_argument("--episodes", type=int, required=True, help="number of episodes the dataset should hold")
    c.add_argument("--root", help="dataset folder (default: HF_LEROBOT_HOME/<repo-id>)")
    c.add_argument("--repo-id", help="dataset repo id (default: local/<root folder name>)")
    c.add_argument("--workers", type=int, default=1, help="collection processes (default 1)")
    c.add_argument("--no-images", action="store_true", help="skip the top-down camera")
    c.add_argument("--resume", action="store_true", help="continue an existing dataset up to --episodes")
    c.add_argument("--seed", type=int, default=0, help="seed of the first episode; episode attempt j uses seed+j")
    c.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario config entry, e.g. --set duration=10 (highway-env) or "
                        "--set time_limit_s=20 (drone); recorded in the metadata")
    c.set_defaults(func=cmd_collect)

    i = sub.add_parser("info", help="summarise a dataset: counts, features, scenario mix, expert outcomes")
    i.add_argument("dataset", help="dataset folder, or repo id under HF_LEROBOT_HOME")
    i.set_defaults(func=cmd_info)

    v = sub.add_parser("viz", help="show one episode in Rerun (scene, camera, time series)")
    v.add_argument("dataset", help="dataset folder, or repo id under HF_LEROBOT_HOME")
    v.add_argument("--episode", type=int, required=True, help="episode index")
    v.add_argument("--save", help="write a .rrd file instead of spawning the viewer (works headless)")
    v.set_defaults(func=cmd_viz)

    u = sub.add_parser("push", help="upload a dataset to the Hugging Face Hub with a dataset card")
    u.add_argument("dataset", help="dataset folder, or repo id under HF_LEROBOT_HOME")
    u.add_argument("--repo-id", required=True, help="target Hub dataset repo, user/name")
    u.add_argument("--private", action="store_true", help="create the repo as private")
    u.set_defaults(func=cmd_push)

    t = sub.add_parser("train", help="train a policy (bc, bc_perturb, ccil) with LeRobot's training loop")
    t.add_argument("--policy", required=True, help="policy type: bc, bc_perturb or ccil")
    t.add_argument("--dataset", required=True, help="dataset folder, or repo id under HF_LEROBOT_HOME")
    t.add_argument("--steps", type=int, required=True, help="total optimiser steps (a resumed run continues to it)")
    t.add_argument("--output", required=True, help="run folder (must not exist unless --resume)")
    t.add_argument("--seed", type=int, default=1000, help="seed of initialisation and data order (default 1000)")
    t.add_argument("--batch-size", type=int, default=64, help="batch size (default 64)")
    t.add_argument("--resume", action="store_true", help="continue the run in --output from its last checkpoint")
    t.add_argument("--save-freq", type=int, default=0, help="checkpoint every N steps (default: only the last)")
    t.add_argument("--device", default="cpu", help="torch device (default cpu)")
    t.add_argument("--loader", choices=("vector", "lerobot"), default="vector",
                   help="vector: ilkit's in-memory windows (fast, default); lerobot: LeRobot's delta_timestamps")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a policy config field, e.g. --set sigma=0 --set temporal=mlp (ccil ablations)")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="closed-loop evaluation of policy checkpoints (metrics, table, plots, .rrd)")
    e.add_argument("--policy-path", nargs="*", default=[], metavar="CKPT",
                   help="checkpoint(s): pretrained_model folder or training output dir; LABEL=PATH names the row; "
                        "several with one label are training runs of one method")
    e.add_argument("--env", help=f"scenario: {', '.join(DRIVING_SCENARIOS)} (with --dataset: filter its episodes)")
    e.add_argument("--episodes", type=int, help="number of scenes (default 10; with --dataset: all)")
    e.add_argument("--seed", type=int, default=0, help="seed of the first scene; scene i uses seed+i")
    e.add_argument("--output", required=True, help="output folder")
    e.add_argument("--dataset", help="replay this dataset's scenes (scenario, seed, env config per episode)")
    e.add_argument("--expert-row", action="store_true", help="also evaluate the privileged expert as a row")
    e.add_argument("--device", default="cpu", help="torch device for the policies (default cpu)")
    e.add_argument("--comfort-smoothing", type=int, default=0, metavar="N",
                   help="moving-average window (frames) before differentiating for the comfort check (default 0)")
    e.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a highway-env config entry for seed scenes, e.g. --set duration=10")
    e.set_defaults(func=cmd_eval)
    d = sub.add_parser("dagger", help="DAgger: expert data, train, student rollouts labelled by the expert, "
                                      "aggregate, retrain (any policy, any scenario with an expert)")
    d.add_argument("--env", required=True, help=f"scenario(s), comma-separated: {', '.join(SCENARIO_NAMES)}")
    d.add_argument("--policy", required=True, help="policy type, e.g. safe_drone_il or bc")
    d.add_argument("--iterations", type=int, required=True, help="DAgger iterations after the expert-only one")
    d.add_argument("--output", required=True, help="folder for dataset/ and iter-<k>/ (re-running continues it)")
    d.add_argument("--expert-episodes", type=int, default=50, help="expert episodes of iteration 0 (default 50)")
    d.add_argument("--episodes-per-iteration", type=int, default=20, help="student episodes per iteration (default 20)")
    d.add_argument("--steps", type=int, default=2000, help="training steps per iteration (default 2000)")
    d.add_argument("--batch-size", type=int, default=256, help="batch size (default 256)")
    d.add_argument("--workers", type=int, default=1, help="collection processes (default 1)")
    d.add_argument("--seed", type=int, default=0, help="seed of the first expert episode (default 0)")
    d.add_argument("--images", action="store_true", help="also record the camera (off by default)")
    d.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a policy config field")
    d.add_argument("--env-set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario config entry")
    d.set_defaults(func=cmd_dagger)

    b = sub.add_parser("bench", help="reproduce a paper's experiment: ccil-toy (Fig. 6), ccil (Tables I, II, IV), "
                                     "drone (safe drone IL, Table 1)")
    b.add_argument("name", choices=("ccil-toy", "ccil", "drone"), help="which benchmark")
    b.add_argument("--output", required=True, help="output folder (ccil: re-running it reuses finished runs)")
    b.add_argument("--size", default="small", help="ccil, drone: small (CPU, default), full (the paper's protocol)")
    b.add_argument("--dataset", help="ccil: use this dataset instead of collecting one")
    b.add_argument("--device", default="cpu", help="ccil: torch device (default cpu)")
    b.add_argument("--ablations", help="ccil: Table II rows to run, comma-separated labels or 'all' "
                                       "(default: the size's; e.g. 'std=0,std=1,w/o auxiliary')")
    b.add_argument("--workers", type=int, default=2,
                   help="ccil: processes for collection, training runs and evaluation (default 2, one thread each)")
    b.add_argument("--inits", type=int, default=100, help="ccil-toy: random initialisations per method (default 100)")
    b.add_argument("--steps", type=int, help="ccil-toy: training steps (default 10000)")
    b.add_argument("--seed", type=int, default=0, help="ccil-toy, drone: seed (default 0)")
    b.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="drone: override a policy config field of every student, e.g. --set lambda2=0.0005")
    b.set_defaults(func=cmd_bench)

    m = sub.add_parser("import", help="import robot logs (MCAP: ROS 2 CDR, Foxglove protobuf/JSON) as a dataset")
    m.add_argument("format", choices=("mcap",), help="log format")
    m.add_argument("source", help="an .mcap file, or a folder of them (one or more episodes per file)")
    m.add_argument("--config", required=True, help="YAML mapping of topics to features (docs/MCAP.md)")
    m.add_argument("--root", required=True, help="new dataset folder (must not exist)")
    m.add_argument("--repo-id", help="dataset repo id (default: local/<root folder name>)")
    m.add_argument("--workers", type=int, default=1, help="processes reading files in parallel (default 1)")
    m.add_argument("--skip-bad", action="store_true", help="skip (and list) bad files instead of failing")
    m.set_defaults(func=cmd_import)

    x = sub.add_parser("export", help="export dataset episodes as MCAP with Foxglove schemas")
    x.add_argument("format", choices=("mcap",), help="output format")
    x.add_argument("dataset", help="dataset folder, or repo id under HF_LEROBOT_HOME")
    x.add_argument("--episode", type=int, required=True, help="episode index")
    x.add_argument("--output", required=True, help="output .mcap file (a matching import config is written beside it)")
    x.set_defaults(func=cmd_export)
    return p


def main(argv: list[str] | None = None) -> int:
    _quiet_environment()
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
