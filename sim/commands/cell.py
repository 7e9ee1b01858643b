"""``roboart sim collect | rollout | factors | realise | render``: the PyBullet cell from the command line.

No pybullet import here (``roboart --help`` stays fast); a missing pybullet is one clear line.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from roboart.core.commandline import COMMON
from roboart.core.commandline import int_at_least as _int_at_least


def _require_sim() -> None:
    from roboart.core.registry import require_package

    require_package("pybullet", "sim")


def _config(args):
    from roboart.sim.config import CellConfig

    return CellConfig(resolution=args.resolution, shadows=getattr(args, "shadows", False))


def cmd_collect(args) -> int:
    _require_sim()
    from roboart.sim.collect import collect

    if args.format == "lerobot":
        from roboart.core.registry import require_package

        require_package("pyarrow", "lerobot")
        if args.codec != "png":
            require_package("av", "lerobot")
    summary = collect(args.out, args.episodes, args.factor, args.workers, args.seed_offset, _config(args),
                      args.factors_file, quiet=args.quiet, fmt=args.format, codec=args.codec)
    if not args.quiet:
        print(f"collected {summary['collected']} episodes ({summary['skipped']} already there) into {args.out}; "
              f"demonstrator success {summary['successes']}/{summary['episodes']} "
              f"({summary['success_rate']:.1%}, 95% CI {summary['ci_low']:.1%}-{summary['ci_high']:.1%})",
              file=sys.stderr)
        if "lerobot" in summary:
            lr = summary["lerobot"]
            print(f"LeRobot v3.0 dataset in {args.out}: {lr['episodes']} successful episodes, {lr['frames']} frames, "
                  f"cameras as {lr['codec']}", file=sys.stderr)
    return 0


def cmd_rollout(args) -> int:
    _require_sim()
    from roboart.sim.rollout import rollout

    executor = None
    if args.ray is not None:  # the episodes as Ray tasks: started here (no address) or on a cluster
        from roboart.core.execution import RayExecutor

        executor = RayExecutor(args.ray or None)
    result = rollout(args.policy, args.factor, args.episodes, args.seed, args.workers, _config(args),
                     args.factors_file, args.save_first_frames, quiet=args.quiet, executor=executor)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(out)
    if not args.quiet:
        print(f"{args.policy} under {args.factor}: {result['successes']}/{result['episodes']} "
              f"({result['success_rate']:.1%}, 95% CI {result['ci_low']:.1%}-{result['ci_high']:.1%}) -> {out}",
              file=sys.stderr)
    return 0


def cmd_observations(args) -> int:
    from roboart.sim.collect import observations_at
    from roboart.sim.config import SimError

    try:
        steps = [int(t) for t in args.timesteps.split(",") if t.strip()]
    except ValueError:
        raise SimError(f"--timesteps must be comma-separated integers, got {args.timesteps!r}") from None
    res = observations_at(args.data, args.out, steps, args.episodes)
    if not args.quiet:
        print(f"{args.out}: {res['observations']} observations from {res['episodes']} episodes at timesteps "
              f"{','.join(map(str, steps))} ({res['skipped_past_end']} past an episode's end)")
    return 0


def cmd_factors(args) -> int:
    from roboart.sim.factors import load_realisations

    lib = load_realisations(args.factors_file)
    for name, real in lib.factors.items():
        effects = []
        if real.light != lib.scene.light:
            effects.append(f"light {list(real.light.color)}")
        if real.mat_color != lib.scene.mat_color:
            effects.append(f"mat {list(real.mat_color)}")
        if real.table_height_offset:
            effects.append(f"table {real.table_height_offset:+.3f} m")
        effects += [f"{d.name} ({d.region})" for d in real.distractors]
        print(f"{name:18s} {real.description}" + (f"  [{'; '.join(effects)}]" if effects else ""))
    return 0


def cmd_render(args) -> int:
    _require_sim()
    from roboart.core.observations import save_png

    from roboart.sim.scene import Cell

    with Cell(_config(args), args.factors_file) as cell:
        obs = cell.reset(args.factor, args.seed)
    out = Path(args.out)
    for cam, img in obs.images.items():
        save_png(img, out / f"{cam}.png")
    if not args.quiet:
        print(f"wrote {out / 'overhead.png'} and {out / 'wrist.png'} (target {obs.metadata['target']} at "
              f"overhead pixel {obs.instruction.keypoint})", file=sys.stderr)
    return 0


def cmd_realise(args) -> int:
    from roboart.core.search import read_search

    from roboart.sim.config import SimError
    from roboart.sim.program_realise import ProgramRealiseError, realise_program, write_realisations

    if (args.search is None) == (args.library is None):
        raise SimError("give one of --search RUN_DIR and --library FILE")
    if args.search is not None:
        programs = {f["name"]: f["program"] for f in read_search(args.search)["factors"]}
    else:
        from roboart.core.factors import FactorLibrary

        programs = {f.name: f.program.to_json() for f in FactorLibrary.load(args.library)}
    if args.factor:
        unknown = [n for n in args.factor if n not in programs]
        if unknown:
            raise SimError(f"unknown factor(s) {', '.join(unknown)}; the source has: {', '.join(programs)}")
        programs = {n: programs[n] for n in args.factor}
    chosen, skipped = {}, []
    for name, prog in programs.items():
        try:
            realise_program(prog, name, zoom_mapping=args.zoom_mapping)
        except ProgramRealiseError as exc:
            if args.factor:
                raise
            skipped.append(str(exc))
            continue
        chosen[name] = prog
    if not chosen:
        raise SimError("no factor of the source can be realised in the cell" + (f" ({skipped[0]})" if skipped else ""))
    write_realisations(args.out, chosen, zoom_mapping=args.zoom_mapping,
                       header=f"realised from {args.search or args.library}")
    if not args.quiet:
        print(f"{args.out}: {len(chosen)} factor(s) realised" + (f"; {len(skipped)} skipped:" if skipped else ""),
              file=sys.stderr)
        for why in skipped:
            print(f"  {why}", file=sys.stderr)
    return 0


def register(sub) -> None:
    sim = sub.add_parser("sim", help="the PyBullet robot cell: collect demos, roll out policies, render factors")
    ssub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    sim.set_defaults(func=lambda args: (sim.print_help(), 2)[1])

    cell = argparse.ArgumentParser(add_help=False)
    cell.add_argument("--factors-file", default=None, help="realisation file (default: the paper's twelve factors)")
    cell.add_argument("--resolution", type=_int_at_least(1, "--resolution"), default=96, help="camera resolution (square)")
    cell.add_argument("--shadows", action="store_true", help="render shadows (about twice as slow)")

    p = ssub.add_parser("collect", parents=[COMMON, cell], help="scripted demonstrations as training trajectories")
    p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), required=True)
    p.add_argument("--factor", default="nominal")
    p.add_argument("--out", required=True, help="output directory (episodes/ and observations/)")
    p.add_argument("--workers", type=_int_at_least(1, "--workers"), default=1)
    p.add_argument("--seed-offset", type=_int_at_least(0, "--seed-offset"), default=0, help="first seed (seeds are offset .. offset+N-1)")
    p.add_argument("--format", choices=("roboart", "lerobot"), default="roboart",
                   help="lerobot: OUT is also a LeRobot v3.0 dataset of the successful episodes (meta/, data/, "
                        "videos/; needs the lerobot extra) instead of observations/")
    p.add_argument("--codec", choices=("av1", "h264", "png"), default="av1",
                   help="with --format lerobot: cameras as AV1 video (LeRobot's default), H.264 video, or "
                        "lossless PNG images in the parquet")
    p.set_defaults(func=cmd_collect)

    p = ssub.add_parser("rollout", parents=[COMMON, cell], help="success rate of a policy under one factor")
    p.add_argument("--policy", required=True, help="'scripted' (the demonstrator) or a policy checkpoint")
    p.add_argument("--factor", default="nominal")
    p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), required=True)
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0, help="first seed: the same seeds under every factor")
    p.add_argument("--out", required=True, help="result.json")
    p.add_argument("--workers", type=_int_at_least(1, "--workers"), default=1)
    p.add_argument("--save-first-frames", default=None, metavar="DIR",
                   help="also write the real first-timestep observations as an ObservationSet")
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the episodes as Ray tasks instead of --workers processes (the ray extra): on a Ray "
                        "instance started here, or on the cluster at ADDRESS (auto, ray://head:10001)")
    p.set_defaults(func=cmd_rollout)

    p = ssub.add_parser("observations", parents=[COMMON],
                        help="an ObservationSet of several timesteps of collected episodes (S_nom / S_val)")
    p.add_argument("--data", required=True, help="a `roboart sim collect` directory")
    p.add_argument("--timesteps", required=True, help="comma-separated timesteps, e.g. 0,4,8")
    p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), default=None,
                   help="use the first N successful episodes (default: all)")
    p.add_argument("--out", required=True, help="output ObservationSet directory")
    p.set_defaults(func=cmd_observations)

    p = ssub.add_parser("factors", parents=[COMMON, cell], help="list the factors of the realisation file")
    p.set_defaults(func=cmd_factors)

    p = ssub.add_parser("realise", parents=[COMMON],
                        help="a realisation file for edit programs: a search's factors or a factor library's")
    p.add_argument("--search", default=None, metavar="RUN_DIR", help="a run directory with search.json (or the file)")
    p.add_argument("--library", default=None, metavar="FILE", help="a factor library (TOML) instead")
    p.add_argument("--factor", action="append", default=None, metavar="NAME",
                   help="only this factor (repeatable; default: every factor the cell can realise)")
    p.add_argument("--zoom-mapping", choices=("measured", "paper"), default="measured",
                   help="zoom about the table -> table height: the measured mat width (default) or the "
                        "paper's anchor (zoom 1.15 = +6 cm)")
    p.add_argument("--out", required=True, help="the realisation file to write (for --factors-file)")
    p.set_defaults(func=cmd_realise)

    p = ssub.add_parser("render", parents=[COMMON, cell], help="overhead.png and wrist.png of one scene")
    p.add_argument("--factor", default="nominal")
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_render)
