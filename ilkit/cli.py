"""The `ilkit` command line. Start-up stays lazy: nothing heavy (torch, LeRobot, simulators) is imported
until a subcommand runs."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ilkit import __version__

SCENARIO_NAMES = ("highway", "merge", "roundabout", "intersection")


def _quiet_environment() -> None:
    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")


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
    raise SystemExit(f"error: no dataset at {value!r} (not a folder, nor a repo id under HF_LEROBOT_HOME)")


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
                                        images=not args.no_images, resume=args.resume, seed=args.seed))
    except FileExistsError as e:
        raise SystemExit(f"error: {e}")
    print(report.summary())
    print(f"dataset: {root}  (repo id {repo_id})")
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
    c.set_defaults(func=cmd_collect)
    return p


def main(argv: list[str] | None = None) -> int:
    _quiet_environment()
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
