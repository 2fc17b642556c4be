"""The ``auvftc`` command line: build, validate, catalogue, run, demo, bench.

Exit status: 0 success, 1 a check failed (e.g. validation problems), 2 bad usage or
invalid configuration (the message says what to change).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import AuvftcError
from .paths import BUILD_DIR, CATALOGUE_DOC, ROOT



def _cmd_build(args) -> int:
    if args.standalone:
        from .standalone.build import STANDALONE_DIR, build_standalone
        out = Path(args.out) if args.out is not None else STANDALONE_DIR
        for path in build_standalone(args.names or None, out, report=print):
            print(f"built {path} (standalone: no Python needed)")
        return 0
    from .fmi.build import build_all
    out = Path(args.out) if args.out is not None else BUILD_DIR
    for path in build_all(out, args.names or None, binary=args.binary, report=print):
        print(f"built {path}")
    return 0


def _cmd_validate(args) -> int:
    from .fmi.build import main_validate
    return main_validate(Path(args.dir))


def _cmd_catalogue(args) -> int:
    from .fmi import catalogue
    from .fmi.build import ensure_built
    ensure_built()
    text = catalogue.catalogue(BUILD_DIR)
    if args.write:
        catalogue.write_into(CATALOGUE_DOC, text)
        print(f"{CATALOGUE_DOC.relative_to(ROOT)} catalogue updated")
    else:
        print(text)
    return 0


def _cmd_demo(args) -> int:
    from .experiments.demo import run_demo
    from .experiments.results import fresh_output_dir
    out = Path(args.out) if args.out else fresh_output_dir(Path("results") / "demo")
    run_demo(out, force=args.force)
    return 0


def _cmd_run(args) -> int:
    from .experiments.report import sweep_table, table
    from .experiments.runner import Interrupted, run_scenario
    from .experiments.scenario import load_scenario
    scn = load_scenario(args.scenario)
    if args.runs is not None:
        scn = scn.with_runs(args.runs)
    out = Path(args.out) if args.out else None
    try:
        doc = run_scenario(scn, out, jobs=args.jobs, force=args.force, mode=args.mode,
                           executor=args.executor, scheduler=args.scheduler,
                           resume=args.resume, fmus=args.fmus)
    except Interrupted as exc:
        name = {2: "SIGINT", 15: "SIGTERM"}.get(exc.signum, f"signal {exc.signum}")
        if exc.folder is not None:
            again = f"auvftc run {args.scenario or scn.path} --out {exc.folder} --resume"
            if exc.folder.name.endswith(".replacing"):
                again = (f"auvftc run {args.scenario or scn.path} --out "
                         f"{exc.folder.parent / exc.folder.name[1:-len('.replacing')]} "
                         "--resume --force")
            print(f"\nauvftc run: interrupted ({name}): {exc.done} of {exc.total} runs "
                  f"finished, kept in {exc.folder / 'runs.parquet'}; no metrics.json was "
                  f"written. Finish with: {again}", file=sys.stderr)
        else:
            print(f"\nauvftc run: interrupted ({name}) before any run finished; nothing "
                  "was written", file=sys.stderr)
        return exc.exit_code
    out = Path(doc["folder"])
    print()
    print(f"{scn.name}: {scn.description}")
    fmus = "" if args.mode != "fmu" else f" ({args.fmus} FMUs)"
    print(f"{scn.runs} run(s) per variant, {scn.steps} steps, mode {args.mode}{fmus}, executor "
          f"{args.executor} ({doc['workers']} worker(s)); mean ± 95 % CI of the mean, "
          "thesis values in brackets")
    print(table(doc))
    sweep = sweep_table(doc)
    if sweep:
        print()
        print(sweep)
    print(f"\nwrote {out / 'metrics.json'}, {out / 'runs.parquet'}, {out / 'series'}/, "
          f"{out / 'report.md'} and figures")
    return 0


def _cmd_export(args) -> int:
    from .experiments.export import export
    system = export(args.scenario, args.format, Path(args.dir), variant=args.variant,
                    case=args.case, drift=args.drift, seed=args.seed, force=args.force)
    spec = system.spec
    print(f"wrote {system.path} ({args.format}): scenario '{system.scenario.name}', variant "
          f"'{spec.variant.name}', case '{spec.case}', drift {spec.drift:g}, seed {spec.seed}; "
          f"{len(system.units)} FMUs, {len(system.connections)} connections, "
          f"{system.steps} steps of {system.scenario.Ts:g} s")
    return 0


def _cmd_bench(args) -> int:
    import os
    # Timing hygiene: one BLAS/OpenMP thread, set before numpy is first imported (the
    # bench also limits an already loaded OpenBLAS at run time and reports both).
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    import dataclasses
    from .bench import BenchConfig, format_tables, run_bench
    from .experiments.results import check_output_dir, fresh_output_dir
    only = tuple(dict.fromkeys(f.strip() for arg in args.only or () for f in arg.split(",")
                               if f.strip()))
    cfg = dataclasses.replace(BenchConfig.preset(args.quick), only=only)
    out = Path(args.out) if args.out else fresh_output_dir(Path("results") / "bench")
    check_output_dir(out, args.force)
    doc = run_bench(out, force=args.force, config=cfg)
    print(format_tables(doc))
    figures = ", growth.png, qp_times.png" if (out / "growth.png").is_file() else ""
    print(f"\nwrote {out / 'bench.json'}, {out / 'table.txt'}{figures} "
          f"({doc['total_s']:.0f} s)")
    failed = (doc.get("peers") or {}).get("failed")
    if failed:
        print(f"auvftc bench: peers: {failed}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="auvftc", description="Fault-tolerant MPC of an AUV as FMI 2.0 co-simulation units")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("build", help="build every FMU in fmus/ into fmus/build/")
    p.add_argument("names", nargs="*", help="only these units (default: all)")
    p.add_argument("--out", default=None,
                   help="destination folder (default fmus/build/, with --standalone "
                        "fmus/build/standalone/)")
    p.add_argument("--standalone", action="store_true",
                   help="build the self-contained C FMUs (no Python needed; linux64, win64 "
                        "and sources/) of the units that have one")
    p.add_argument("--binary", choices=("native", "pythonfmu"), default="native",
                   help="Linux binary: auvftc's native layer (default; needs a C compiler "
                        "and the Python headers) or pythonfmu's")
    p.set_defaults(func=_cmd_build)
    p = sub.add_parser("validate", help="run fmpy's validation on every built FMU")
    p.add_argument("--dir", default=str(BUILD_DIR), help="folder of the built FMUs")
    p.set_defaults(func=_cmd_validate)
    p = sub.add_parser("catalogue", help="print (or --write into docs/fmus.md) the FMU catalogue")
    p.add_argument("--write", action="store_true", help="update docs/fmus.md in place")
    p.set_defaults(func=_cmd_catalogue)
    p = sub.add_parser("run", help="run a scenario (default: scenarios/default.toml)")
    p.add_argument("scenario", nargs="?", default=None,
                   help="scenario file or name in scenarios/ (default: default)")
    p.add_argument("--runs", type=int, default=None,
                   help="Monte Carlo runs per variant (default: the scenario's)")
    p.add_argument("--jobs", type=int, default=1,
                   help="worker processes, or Dask workers of the LocalCluster (default 1)")
    p.add_argument("--executor", choices=("processes", "dask"), default="processes",
                   help="processes: worker processes on this machine (default); dask: a "
                        "Dask LocalCluster of --jobs workers, or --scheduler's cluster "
                        "(pip install 'auvftc[dask]'; docs/scale.md)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="with --executor dask: the scheduler to use (e.g. tcp://host:8786)")
    p.add_argument("--resume", action="store_true",
                   help="finish an interrupted run in --out: only the missing runs, then "
                        "every output")
    p.add_argument("--mode", choices=("fmu", "in-process"), default="fmu",
                   help="FMUs through the fmpy master (default) or the library objects")
    p.add_argument("--fmus", choices=("python", "standalone"), default="python",
                   help="with --mode fmu: the Python FMUs (default) or the standalone C FMUs "
                        "of the units that have one (the others stay Python)")
    p.add_argument("--out", default=None,
                   help="results folder (default: results/<scenario>, or the first free "
                        "results/<scenario>-N: never overwritten)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing results folder (when the new one is complete)")
    p.set_defaults(func=_cmd_run)
    p = sub.add_parser("demo", help="open-loop demo of the plant and fault FMUs")
    p.add_argument("--out", default=None, help="results folder (default: results/demo)")
    p.add_argument("--force", action="store_true", help="replace an existing results folder")
    p.set_defaults(func=_cmd_demo)
    p = sub.add_parser("bench", help="runtime and scaling benchmarks (bench.json, PNGs, "
                       "tables beside the thesis's)")
    p.add_argument("--out", default=None,
                   help="results folder (default: results/bench, or the first free "
                        "results/bench-N: never overwritten)")
    p.add_argument("--quick", action="store_true",
                   help="a subset of the grid and shorter loops (under two minutes)")
    p.add_argument("--force", action="store_true", help="replace an existing results folder")
    p.add_argument("--only", action="append", metavar="FAMILY",
                   help="run only these benchmark families (repeat or comma-separate: "
                        "qp, kernel, controllers, observers, fmu, e4_2, standalone, scale, "
                        "peers; default all; kernel and observers run qp too)")
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser("export", help="write one run of a scenario as an OSP system structure "
                                      "or an SSP archive with its FMUs (docs/interop.md)")
    p.add_argument("scenario", help="scenario file or name in scenarios/")
    p.add_argument("dir", help="output folder (must be empty or new; --force replaces it)")
    p.add_argument("--format", choices=("osp", "ssp"), required=True,
                   help="osp: OspSystemStructure.xml + FMUs; ssp: an SSP 1.0 .ssp archive")
    p.add_argument("--variant", default=None, help="variant name (default: the first)")
    p.add_argument("--case", default=None, help="fault case (default: the first)")
    p.add_argument("--drift", type=float, default=None, help="drift level (default: the first)")
    p.add_argument("--seed", type=int, default=None, help="seed (default: the scenario's)")
    p.add_argument("--force", action="store_true", help="replace a non-empty output folder")
    p.set_defaults(func=_cmd_export)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except AuvftcError as exc:
        print(f"auvftc {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
