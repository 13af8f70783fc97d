"""The `ilkit` command line. Start-up stays lazy: nothing heavy (torch, LeRobot, simulators) is imported
until a subcommand runs."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import NoReturn

from ilkit import __version__

SCENARIO_NAMES = ("highway", "merge", "roundabout", "intersection")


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
    """A dataset given as a folder or as a repo id under HF_LEROBOT_HOME."""
    path = Path(value).expanduser()
    if path.exists():
        return resolve_dataset(str(path), None)
    if "/" in value and not value.startswith((".", "/")):
        root, repo_id = resolve_dataset(None, value)
        if root.exists():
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

    scenarios = [s.strip() for s in args.env.split(",") if s.strip()]
    unknown = [s for s in scenarios if s not in SCENARIO_NAMES]
    if unknown or not scenarios:
        raise SystemExit(f"error: unknown scenario {', '.join(unknown) or repr(args.env)}; "
                         f"choose from: {', '.join(SCENARIO_NAMES)} (comma-separate several)")
    if args.episodes < 1 or args.workers < 1:
        raise SystemExit("error: --episodes and --workers must be >= 1")
    root, repo_id = resolve_dataset(args.root, args.repo_id, default_name=f"ilkit-{'-'.join(scenarios)}")
    try:
        report = collect(CollectRequest(scenarios, args.episodes, root, repo_id, args.workers,
                                        images=not args.no_images, resume=args.resume, seed=args.seed,
                                        config=parse_overrides(args.set)))
    except FileExistsError as e:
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
                   help="override a highway-env config entry, e.g. --set duration=10 (recorded in the metadata)")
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
    return p


def main(argv: list[str] | None = None) -> int:
    _quiet_environment()
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
