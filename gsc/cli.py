"""The `gsc` command line: thin wrappers that parse arguments, build a config and call the library.

A user's mistake (a bad flag value, plan JSON, task file, session or checkpoint) prints one
`error: ...` line and exits with 2; settings are checked before any worker starts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

PRECISIONS = ("fp32", "bf16")  # the keys of gsc.models.library.PRECISIONS (the CLI imports torch only for a command)
LOOP_MODES = ("replan", "open", "blind")  # gsc.eval.evaluate.LOOP_MODES, for the same reason
PRECISION_HELP = "the score networks' (default: bf16 where the CPU has native bf16, else fp32)"
PRESETS = ("full", "paper", "search")  # the keys of gsc.planning.planner.PRESETS
SPLITS = ("dev", "test")  # the keys of gsc.eval.evaluate.SPLITS
PLANNERS = ("gsc", "random_cem", "policy_cem", "policy_shooting", "oracle")  # gsc.eval.evaluate.PLANNERS


class UsageError(ValueError):
    """A command-line value that cannot be used (printed as one `error:` line, exit code 2)."""


def _json_arg(text: str | None, flag: str) -> dict:
    """A JSON object given on the command line, or {}."""
    if not text:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise UsageError(f"{flag}: not valid JSON ({e.msg} at character {e.pos}): {text}") from None
    if not isinstance(value, dict):
        raise UsageError(f"{flag}: expected a JSON object like '{{\"gamma\": 0.5}}', got {text}")
    return value


def _names(text: str | None) -> tuple[str, ...] | None:
    return None if text is None else tuple(t.strip() for t in text.split(",") if t.strip())


def _write_json(path: str | None, payload: dict) -> None:
    text = json.dumps(payload, indent=2, sort_keys=False)
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(text + "\n")
    print(text)


# --- gsc world ----------------------------------------------------------------------------------


def _world_demo(args: argparse.Namespace) -> int:
    from gsc.world.oracle import run_demo

    return 0 if run_demo(args.task, seed=args.seed, echo=print) else 1


def _world_check(args: argparse.Namespace) -> int:
    from gsc.world.check import CheckConfig, run_check

    tasks, files = _names(args.tasks), _names(args.task_file) or ()
    report = run_check(CheckConfig(seeds=args.seeds, oracle_seeds=args.oracle_seeds, seed=args.seed, tasks=tasks,
                                   task_files=files, primitives=tasks is None and not files))
    _write_json(args.json, report)
    return 0


def _add_world(sub: argparse._SubParsersAction) -> None:
    world = sub.add_parser("world", help="the PyBullet table world").add_subparsers(dest="world_cmd", required=True)
    demo = world.add_parser("demo", help="run the scripted oracle on one task and print each step")
    demo.add_argument("--task", default="hook_reach/1")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_world_demo)
    check = world.add_parser("check", help="measure primitive success, task sampling, oracle success, speed")
    check.add_argument("--seeds", type=int, default=100, help="scenes per primitive and seeds per task sampler")
    check.add_argument("--oracle-seeds", type=int, default=20, help="seeds per task for the oracle")
    check.add_argument("--seed", type=int, default=0)
    check.add_argument("--tasks", default=None, help="comma-separated: check only these tasks (the ten or heldout/NAME), not the primitives")
    check.add_argument("--task-file", default=None, help="comma-separated task files: check these tasks, not the primitives")
    check.add_argument("--json", default=None)
    check.set_defaults(func=_world_check)


# --- gsc collect ------------------------------------------------------------------------------


def _collect(args: argparse.Namespace) -> int:
    from gsc.data.collect import CollectConfig, collect

    from gsc.runner import make_runner

    config = CollectConfig(skill=args.skill, successes=args.successes, workers=args.workers, out=args.out,
                           seed=args.seed, shard_size=args.shard_size)
    _write_json(None, collect(config, runner=make_runner(args.workers, args.ray)))
    return 0


def _add_collect(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("collect", help="random-agent data for one skill, in resumable shards")
    p.add_argument("--skill", required=True, choices=["pick", "place", "pull", "push"])
    p.add_argument("--successes", type=int, default=5000)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", default="data")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--shard-size", type=int, default=50)
    p.add_argument("--ray", default=None, help="run on Ray: 'local' or a cluster address (default: local processes)")
    p.set_defaults(func=_collect)


# --- gsc train --------------------------------------------------------------------------------


def _train(args: argparse.Namespace) -> int:
    from gsc.models.train import TrainConfig, train

    parts = tuple(args.parts.split(",")) if args.parts else TrainConfig(skill=args.skill).parts
    config = TrainConfig(skill=args.skill, data=args.data, out=args.out, steps=args.steps, batch=args.batch,
                         q_steps=args.q_steps, seed=args.seed, threads=args.threads, successes=args.successes, parts=parts,
                         init=args.init, min_hand_room=args.min_hand_room, **({} if args.lr is None else {"lr": args.lr}))
    _write_json(None, train(config))
    return 0


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train one skill's score network and success classifier")
    p.add_argument("--skill", required=True, choices=["pick", "place", "pull", "push"])
    p.add_argument("--data", default="data")
    p.add_argument("--out", default="assets/models")
    p.add_argument("--steps", type=int, default=10000)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--q-steps", type=int, default=4000)
    p.add_argument("--successes", type=int, default=None, help="train on the dataset prefix holding this many successes")
    p.add_argument("--lr", type=float, default=None, help="the score network's peak learning rate (default 5e-4)")
    p.add_argument("--init", default=None, metavar="ROOT",
                   help="fine-tune the score network from the skill's checkpoint under ROOT (e.g. assets/models)")
    p.add_argument("--min-hand-room", type=float, default=None, metavar="M",
                   help="place: train the score network on the successes whose hand kept M metres from anything reaching up to it")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--parts", default=None, help="retrain only these of q,qa,dynamics, comma-separated (default: every model)")
    p.set_defaults(func=_train)


# --- gsc models -------------------------------------------------------------------------------


def _models_check(args: argparse.Namespace) -> int:
    from gsc.eval.models_check import ModelsCheckConfig, run_models_check

    skills = tuple(args.skills.split(",")) if args.skills else ModelsCheckConfig().skills
    guidance = {} if args.start_guidance is None else {"start_guidance": args.start_guidance}
    config = ModelsCheckConfig(scenes=args.scenes, skills=skills, sampler=args.sampler, steps=args.steps, models=args.models,
                              precision=args.precision, corrector=args.corrector, scene_set=args.scene_set, preset=args.preset,
                              **guidance)
    _write_json(args.json, run_models_check(config))
    return 0


def _add_models(sub: argparse._SubParsersAction) -> None:
    models = sub.add_parser("models", help="the skill models").add_subparsers(dest="models_cmd", required=True)
    check = models.add_parser("check", help="each skill model's success in the simulator beside its data's")
    check.add_argument("--scenes", type=int, default=200)
    check.add_argument("--skills", default=None, help="comma-separated (default: all four)")
    check.add_argument("--sampler", default="fast", choices=["fast", "ancestral"])
    check.add_argument("--steps", type=int, default=None)
    check.add_argument("--corrector", type=int, default=0, help="Langevin corrector steps per noise level (default: none, as plans)")
    check.add_argument("--start-guidance", type=float, default=None, metavar="W",
                       help="classifier-free guidance on the start state, weight W (default 2; 0: none, as plans)")
    check.add_argument("--scene-set", type=int, default=0, help="which held-out scenes (default 0; 1, 2, ...: further disjoint sets)")
    check.add_argument("--preset", default=None, choices=PRESETS,
                       help="plan each sample with this planner preset (default: the model's own sample, no repair)")
    check.add_argument("--models", default=None, help="checkpoint root (default: the shipped models)")
    check.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    check.add_argument("--json", default=None)
    check.set_defaults(func=_models_check)


# --- gsc eval, gsc bench ----------------------------------------------------------------------


def _eval(args: argparse.Namespace) -> int:
    from gsc.eval.evaluate import EvalConfig, evaluate
    from gsc.runner import make_runner

    if args.task is None and args.task_file is None:
        raise UsageError("give --task NAME or --task-file FILE")
    config = EvalConfig(task=args.task, task_file=args.task_file, planner=args.planner, preset=args.preset, split=args.split,
                        trials=args.trials, workers=args.workers, seed=args.seed, out=args.out, best_of=args.best_of,
                        plan=_json_arg(args.plan, "--plan"), cem=_json_arg(args.cem, "--cem"), models=args.models,
                        precision=args.precision, closed_loop=args.closed_loop, perturb_after=args.perturb_after)
    _write_json(None, evaluate(config, runner=make_runner(args.workers, args.ray))["summary"])
    return 0


def _study(args: argparse.Namespace) -> int:
    from gsc.eval.evaluate import EvalConfig
    from gsc.eval.studies import STUDIES
    from gsc.runner import make_runner
    from gsc.world.tasks import get

    base = EvalConfig(task="hook_reach/1", preset=args.preset, split=args.split, trials=args.trials, workers=args.workers,
                      seed=args.seed, best_of=args.best_of, plan=_json_arg(args.plan, "--plan"), cem=_json_arg(args.cem, "--cem"),
                      models=args.models, precision=args.precision)
    kwargs = {}
    if args.name in ("main", "heldout"):
        kwargs["presets"] = _names(args.presets)
        for preset in kwargs["presets"]:
            EvalConfig(task="hook_reach/1", preset=preset, plan=base.plan)  # a bad preset or plan fails before any trial
    if args.name in ("main", "search"):
        kwargs["tasks"] = _names(args.tasks) or tuple(_default_tasks())
        for task in kwargs["tasks"]:
            get(task)
    if args.name == "main":
        kwargs["planners"] = _names(args.planners)
        for planner in kwargs["planners"]:
            EvalConfig(task="hook_reach/1", planner=planner, cem=base.cem)
    root = Path(args.results) / (base.split or f"seed_{base.seed}")
    _write_json(None, STUDIES[args.name](base, root, runner=make_runner(args.workers, args.ray), **kwargs))
    return 0


def _default_tasks():
    from gsc.world.tasks import TASKS

    return TASKS


def _report(args: argparse.Namespace) -> int:
    from gsc.eval.report import build, markdown

    print(markdown(build(args.results, args.split)))
    return 0


def _bench_sampler(args: argparse.Namespace) -> int:
    import torch

    from gsc.eval.bench_sampler import BenchConfig, run_bench

    torch.set_num_threads(args.threads)
    _write_json(args.json, run_bench(BenchConfig(precision=args.precision, models=args.models)))
    return 0


def _bench_plan(args: argparse.Namespace) -> int:
    from gsc.eval.bench_plan import BenchPlanConfig, run_bench_plan

    config = BenchPlanConfig(tasks=_names(args.tasks) or BenchPlanConfig().tasks, plans=args.plans, threads=args.threads,
                             preset=args.preset, models=args.models, precision=args.precision)
    _write_json(args.json, run_bench_plan(config))
    return 0


def _bench_planners(args: argparse.Namespace) -> int:
    from gsc.eval.bench_planners import BenchPlannersConfig, run_bench_planners

    config = BenchPlannersConfig(task=args.task, planners=_names(args.planners), plans=args.plans, threads=args.threads,
                                 cem=_json_arg(args.cem, "--cem"), models=args.models, precision=args.precision)
    _write_json(args.json, run_bench_planners(config))
    return 0


def _bench_perception(args: argparse.Namespace) -> int:
    from gsc.eval.bench_perception import BenchPerceptionConfig, run_bench_perception

    given = {"seed": args.seed, "cameras": args.cameras, "tags": args.tags}
    config = BenchPerceptionConfig(scenes=args.scenes, calibration=args.calib, **{k: v for k, v in given.items() if v is not None})
    _write_json(args.json, run_bench_perception(config))
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a planner on a task in the simulator")
    p.add_argument("--task", default=None, help="one of the ten tasks or heldout/NAME")
    p.add_argument("--task-file", default=None, help="a task file (assets/tasks/*.json has the ten)")
    p.add_argument("--planner", default="gsc", choices=PLANNERS)
    p.add_argument("--preset", default="full", choices=PRESETS, help="GSC's settings (default full); --plan goes on top")
    p.add_argument("--split", default=None, choices=SPLITS, help="dev (seed 0, the default) or test (report only)")
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int, default=None, help="trial seeds of your own instead of a split's")
    p.add_argument("--out", default=None, help="the result file; a run stopped half-way resumes from it")
    p.add_argument("--best-of", type=int, default=5)
    p.add_argument("--plan", default=None, help='GSC parameters as JSON, e.g. \'{"gamma": 0.5, "candidates": 32}\'')
    p.add_argument("--cem", default=None, help="CEM parameters as JSON")
    p.add_argument("--models", default=None)
    p.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    p.add_argument("--ray", default=None, help="run on Ray: 'local' or a cluster address (default: local processes)")
    p.add_argument("--closed-loop", default=None, choices=LOOP_MODES,
                   help="execute-monitor-replan, or its baselines: open loop, or blind (the rehearsed motions replayed)")
    p.add_argument("--perturb-after", type=int, default=None, help="displace an object 5-10 cm after this step (1-based)")
    p.set_defaults(func=_eval)
    st = sub.add_parser("study", help="an evaluation campaign: main table, held-out suite, constraints, gamma, search, closed loop")
    st.add_argument("name", choices=["main", "heldout", "constraints", "gamma", "search", "closed_loop"])
    st.add_argument("--split", default=None, choices=SPLITS, help="dev (the default) or test; results go under RESULTS/SPLIT")
    st.add_argument("--preset", default="full", choices=PRESETS, help="GSC's settings where the study does not set them")
    st.add_argument("--presets", default="full,paper", help="main, heldout: the GSC presets to run (comma-separated)")
    st.add_argument("--trials", type=int, default=100)
    st.add_argument("--workers", type=int, default=1)
    st.add_argument("--seed", type=int, default=None, help="trial seeds of your own instead of a split's")
    st.add_argument("--best-of", type=int, default=5)
    st.add_argument("--plan", default=None, help="GSC parameters as JSON")
    st.add_argument("--cem", default=None, help="CEM parameters as JSON")
    st.add_argument("--tasks", default=None, help="main, search: comma-separated tasks (default: all ten)")
    st.add_argument("--planners", default="gsc,random_cem,policy_cem", help="main: comma-separated planners")
    st.add_argument("--results", default="docs/results")
    st.add_argument("--models", default=None)
    st.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    st.add_argument("--ray", default=None)
    st.set_defaults(func=_study)
    r = sub.add_parser("report", help="results -> markdown tables, summary.json, failures and a bar chart")
    r.add_argument("--results", default="docs/results")
    r.add_argument("--split", default="test", choices=SPLITS)
    r.set_defaults(func=_report)
    bench = sub.add_parser("bench", help="speed benchmarks").add_subparsers(dest="bench_cmd", required=True)
    b = bench.add_parser("sampler", help="planner speed, side by side with the official structure")
    b.add_argument("--json", default=None)
    b.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    b.add_argument("--threads", type=int, default=2)
    b.add_argument("--models", default=None)
    b.set_defaults(func=_bench_sampler)
    bp = bench.add_parser("plan", help="every task's whole plan, timed by part (median of several), in one process")
    bp.add_argument("--json", default=None)
    bp.add_argument("--tasks", default=None, help="comma-separated (default: the ten)")
    bp.add_argument("--plans", type=int, default=5, help="plans per task (the dev split's first scenes)")
    bp.add_argument("--threads", type=int, default=2)
    bp.add_argument("--preset", default="full", choices=PRESETS)
    bp.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    bp.add_argument("--models", default=None)
    bp.set_defaults(func=_bench_plan)
    bl = bench.add_parser("planners", help="GSC presets and the CEM baselines planning the same scenes, seconds per plan and ratios")
    bl.add_argument("--json", default=None)
    bl.add_argument("--task", default="constrained_packing/3", help="the task planned (default: an eight-link one)")
    bl.add_argument("--planners", default="gsc_full,gsc_paper,policy_cem",
                    help="comma-separated: gsc_PRESET, policy_cem, random_cem, policy_shooting")
    bl.add_argument("--plans", type=int, default=3, help="plans per planner (the dev split's first scenes)")
    bl.add_argument("--threads", type=int, default=2)
    bl.add_argument("--cem", default=None, help="CEM parameters as JSON (as gsc eval --cem)")
    bl.add_argument("--precision", default=None, choices=PRECISIONS, help=PRECISION_HELP)
    bl.add_argument("--models", default=None)
    bl.set_defaults(func=_bench_planners)
    bq = bench.add_parser("perception", help="every task's start scene seen by the cameras, clean and degraded")
    bq.add_argument("--json", default=None)
    bq.add_argument("--scenes", type=int, default=100, help="scene i is task i mod 10 (default 100)")
    bq.add_argument("--seed", type=int, default=None, help="the first scene seed (default 70000)")
    bq.add_argument("--cameras", default=None, help="camera calibration JSON, one camera or several (default: the shipped overhead one)")
    bq.add_argument("--tags", default=None, help="tag map JSON (default: the shipped one)")
    bq.add_argument("--calib", default=None, help="robot calibration JSON (its perception pose)")
    bq.set_defaults(func=_bench_perception)


# --- gsc toy ------------------------------------------------------------------------------------


def _toy(args: argparse.Namespace) -> int:
    from gsc.toy.figure import run_toy_figure

    report = run_toy_figure(png=args.png, seed=args.seed)
    _write_json(args.json, report)
    return 0


def _add_toy(sub: argparse._SubParsersAction) -> None:
    toy = sub.add_parser("toy", help="the paper's 2-D toy domain: train, compose, draw the figure")
    toy.add_argument("--png", default="docs/toy.png")
    toy.add_argument("--json", default=None)
    toy.add_argument("--seed", type=int, default=0)
    toy.set_defaults(func=_toy)


def _export(args: argparse.Namespace) -> int:
    from gsc.export import session_glb

    if not args.glb.endswith(".glb"):
        raise UsageError(f"--glb {args.glb}: the file name must end in .glb (glTF binary)")
    data, what = session_glb(args.session, args.what)
    path = Path(args.glb)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as e:
        raise UsageError(f"--glb {args.glb}: cannot write it ({e.strerror or e})") from None
    print(f"{path}: {what} ({len(data) / 1024:.0f} KiB)")
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="a session's scene or chosen plan to glTF (.glb), through trimesh")
    p.add_argument("--session", required=True, help="sessions/NAME (or its session.json)")
    p.add_argument("--glb", required=True, help="the .glb file to write")
    p.add_argument("--what", choices=["plan", "scene"], default=None,
                   help="plan: one node per state of the chosen chain (default where the session has a plan); scene: its scene")
    p.set_defaults(func=_export)


def build_parser() -> argparse.ArgumentParser:
    from gsc.execution.commands import add_execute
    from gsc.perception.commands import add_perceive

    parser = argparse.ArgumentParser(prog="gsc", description="Generative Skill Chaining")
    sub = parser.add_subparsers(dest="cmd", required=True)
    add_execute(sub)
    _add_export(sub)
    add_perceive(sub)
    _add_world(sub)
    _add_collect(sub)
    _add_train(sub)
    _add_models(sub)
    _add_eval(sub)
    _add_toy(sub)
    return parser


def user_errors() -> tuple[type[Exception], ...]:
    """The exceptions that mean bad input, not a bug: printed as one line."""
    from gsc.eval.evaluate import EvalError
    from gsc.models.checkpoint import CheckpointError
    from gsc.planning.planner import PlanningError
    from gsc.session import SessionError
    from gsc.world.scene import SceneError
    from gsc.world.skeleton import SkeletonError
    from gsc.world.tasks import TaskError

    return UsageError, EvalError, TaskError, PlanningError, SessionError, CheckpointError, SceneError, SkeletonError


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except user_errors() as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
