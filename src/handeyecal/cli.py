"""Command line: ``handeyecal demo | calibrate | simulate``.

A thin layer: it parses arguments, calls library functions and maps typed errors to exit codes and one clear line
(0 success, 2 usage or configuration error, 3 data not usable). Heavy imports happen after argument parsing so that
``--help`` is instant.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_DATA = 3


def _parser() -> argparse.ArgumentParser:
    from ._version import __version__

    p = argparse.ArgumentParser(
        prog="handeyecal",
        description="Robot hand-eye calibration. Exit codes: 0 success (verdict good or usable), 2 usage or "
        "configuration error, 3 data not usable (an error in the data, or a verdict of 'do not use').",
    )
    p.add_argument("--version", action="version", version=f"handeyecal {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("calibrate", help="calibrate from a dataset config (docs/config.md)")
    c.add_argument("config", help="dataset config YAML")
    c.add_argument("--out", required=True, help="output folder for result.json and the exports")
    c.add_argument("--json", action="store_true", help="print result.json to stdout instead of the summary")
    c.add_argument("--quiet", action="store_true", help="print nothing but errors")
    c.add_argument("--workers", type=int, default=None, help="detection processes (default: one per core)")
    c.add_argument("--no-cache", action="store_true", help="detect again even where cached detections exist")
    c.add_argument("--no-report", action="store_true", help="do not write report.html")
    c.add_argument("--force", action="store_true",
                   help="write into --out even when the verdict is 'do not use' and --out holds a previous result "
                   "that was not (by default that previous result is kept and the new run goes to OUT/rejected/)")

    r = sub.add_parser("report", help="rebuild DIR/report.html from DIR/result.json and the cached detections")
    r.add_argument("dir", help="an output folder of 'handeyecal calibrate'")

    d = sub.add_parser("demo", help="calibrate the embedded simulated demo dataset and compare with its ground truth")
    d.add_argument("--out", default="handeyecal-demo", help="output folder (default: ./handeyecal-demo)")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.add_argument("--quiet", action="store_true", help="print nothing but errors")

    from .simulate.dataset import add_simulate_arguments

    add_simulate_arguments(
        sub.add_parser("simulate", help="render a simulated dataset with exact ground truth (images, poses, config)")
    )
    return p


def _run_demo(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    import numpy as np

    from .io.config import load_config
    from .pipeline import run_calibration, write_outputs
    from .se3 import rotation_distance, translation_distance
    from .simulate.dataset import ensure_demo_dataset, read_ground_truth

    data_dir = ensure_demo_dataset()
    truth = read_ground_truth(data_dir)
    out = Path(args.out)
    run = run_calibration(load_config(data_dir / "config.yaml"), cache_dir=out / "cache",
                          progress=not (args.quiet or args.json))
    data = write_outputs(run, out, command=["handeyecal", *args.argv])
    X = np.array(data["hand_eye"]["matrix"])
    err = {
        "rotation_deg": float(np.rad2deg(rotation_distance(X, truth.X))),
        "translation_mm": float(translation_distance(X, truth.X) * 1e3),
    }
    if args.json:
        print(json.dumps({**data, "ground_truth": {"name": truth.X_name, "matrix": truth.X.tolist()}, "error": err},
                         indent=2))
        return EXIT_OK
    if not args.quiet:
        print(f"handeyecal demo: simulated {truth.setup} dataset with exact ground truth ({data_dir})")
        _print_summary(data, str(out))
        t_true = truth.X[:3, 3]
        print(f"  ground truth      {t_true[0]: .5f} {t_true[1]: .5f} {t_true[2]: .5f}  ({truth.X_name}, metres)")
        print(f"  error vs truth    rotation {err['rotation_deg']:.4f} deg, translation {err['translation_mm']:.3f} mm")
    return EXIT_OK


def _print_summary(data: dict, out_dir: str | None = None) -> None:
    """Compact human summary of a result.json dictionary (rich tables on a terminal, plain text otherwise)."""
    from pathlib import Path

    from rich.console import Console
    from rich.table import Table

    con = Console(highlight=False)
    he = data["hand_eye"]
    con.print(f"[bold]{he['name']}[/bold] ({data['setup']}, method {data['method']}, "
              f"{data['n_used']} of {data['n_views']} views used)")
    verdict = data.get("verdict")
    if verdict:
        colour = {"good": "green", "usable": "yellow", "do_not_use": "red"}.get(verdict["level"], "white")
        con.print(f"  verdict           [bold {colour}]{verdict['level'].upper().replace('_', ' ')}[/]")
        for reason in verdict.get("reasons", [])[:3]:
            con.print(f"                    - {reason}")
    findings = [f for f in (data.get("checks") or {}).get("findings", []) if f["severity"] in ("error", "warning")]
    val = data.get("validation") or {}
    for src in (val.get("loo") or {}, val.get("agreement") or {}, val.get("stability") or {}):
        findings += [f for f in src.get("findings", []) if f["severity"] in ("error", "warning")]
    for f in findings:
        views = f" (views {', '.join(map(str, f['views']))})" if f.get("views") else ""
        con.print(f"  [yellow]! {f['code']}{views}[/]: {f['message']} -> {f['advice']}")
    t = he["translation_m"]
    q = he["quaternion_wxyz"]
    con.print(f"  translation \\[m]   {t[0]: .5f} {t[1]: .5f} {t[2]: .5f}")
    con.print(f"  quaternion wxyz   {q[0]: .6f} {q[1]: .6f} {q[2]: .6f} {q[3]: .6f}")
    r = data["residuals"]
    con.print(
        f"  residuals (RMS)   rotation {r['rms_rotation_deg']:.3f} deg, translation {r['rms_translation_mm']:.2f} mm"
    )
    loo = ((data.get("validation") or {}).get("loo") or {}).get("summary")
    if loo:
        con.print(f"  held-out views    median {loo['median_center_mm']:.2f} mm, {loo['median_rotation_deg']:.3f} deg "
                  "(leave-one-view-out prediction error)")
    unc = (data.get("uncertainty") or {}).get(he["name"])
    if unc:
        st, sr = unc["sigma_translation_mm"], unc["sigma_rotation_deg"]
        src = (data.get("uncertainty") or {}).get("source", "noise model")
        con.print(f"  1-sigma           rotation {sr[0]:.3f} {sr[1]:.3f} {sr[2]:.3f} deg, "
                  f"translation {st[0]:.2f} {st[1]:.2f} {st[2]:.2f} mm (per axis; {src})")
    stab = val.get("stability")
    if stab:
        mv = stab["largest_move"]
        name = next((v["image"] for v in data["views"] if v["index"] == mv["view"]), f"view {mv['view']}")
        con.print(f"  stability         one view left out moves it at most {mv['translation_mm']:.2f} mm / "
                  f"{mv['rotation_deg']:.3f} deg ({mv['sigma']:.2f} sigma, without {name}); jackknife "
                  f"{stab['jackknife_over_model_sigma']['translation']:.2f}x the noise model's sigma")
    for pt in (data.get("uncertainty") or {}).get("points", []):
        xyz = " ".join(f"{v:g}" for v in pt["point_m"])
        con.print(f"  point error       ({xyz}) m in {pt['given_frame']}: {pt['sigma_radial_mm']:.2f} mm RMS, "
                  f"{pt['radius95_mm']:.2f} mm at 95% (in {pt['error_frame']})")
    size = (data.get("refinement") or {}).get("target") or {}
    if size.get("estimated") and size.get("measured_size_mm") is not None:
        con.print(f"  target size       measured {size['measured_size_mm']:.3f} +- "
                  f"{size['measured_size_sigma_mm']:.3f} mm (configured {size['configured_size_mm']:.3f} mm; "
                  f"refine.target_scale: {size['mode']})")
    kin = (data.get("refinement") or {}).get("kinematics")
    if kin:
        parts = [f"j{j} {kin['joint_offsets_deg'][j - 1]:+.3f}+-{kin['joint_offsets_sigma_deg'][j - 1]:.3f}"
                 for j in kin["joints_estimated"]]
        con.print(f"  joint offsets     {', '.join(parts)} deg ({kin['model']}; estimated from the joint angles)")
        if kin.get("kinematic_model") == "dh":
            links = [p for p in kin["parameters"] if not p["name"].endswith(".offset")]
            big = sorted(links, key=lambda p: -abs(p["estimate"]) / p["sigma"])[:3]
            con.print(f"  DH parameters     {len(kin['parameters'])} estimated, {len(kin['held'])} held (absorbed by "
                      f"X and Y or redundant), {kin['n_determined']} combinations determined by the data; largest: "
                      + ", ".join(f"{p['name']} {p['estimate']:+.3f}+-{p['sigma']:.3f} {p['unit']}" for p in big))
    intr = data.get("intrinsics")
    if intr:
        rms = f", RMS {intr['rms_px']:.3f} px" if intr.get("rms_px") is not None else ""
        con.print(f"  intrinsics        {intr['source']} ({intr['model']}{rms})")
    failed = [v for v in data["views"] if not v["used"] or v["reason"]]
    if failed:
        tab = Table(title="views not used or with warnings", show_edge=False)
        tab.add_column("view")
        tab.add_column("image")
        tab.add_column("used")
        tab.add_column("reason")
        for v in failed:
            tab.add_row(str(v["index"]), v["image"], "yes" if v["used"] else "no", v["reason"])
        con.print(tab)
    if out_dir:
        con.print(f"  written to        {out_dir}/result.json (+ exports)")
        report = Path(out_dir) / "report.html"
        if report.is_file():
            con.print(f"  report            {report}")


def _run_calibrate(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from .io.config import load_config
    from .pipeline import run_calibration, write_outputs

    config = load_config(args.config)
    out = Path(args.out)
    run = run_calibration(
        config,
        cache_dir=None if args.no_cache else out / "cache",
        progress=not (args.quiet or args.json),
        workers=args.workers,
    )
    data = write_outputs(run, out, command=["handeyecal", *args.argv], report=not args.no_report, force=args.force)
    written = data["provenance"]["output_dir"]
    if args.json:
        print(json.dumps(data, indent=2))
    elif not args.quiet:
        _print_summary(data, written)
    kept = data["provenance"].get("previous_result_kept")
    if kept:
        print(f"handeyecal: verdict DO NOT USE: the previous result {kept} and its exports are kept; this run is "
              f"in {written}/ (--force replaces the previous one)", file=sys.stderr)
    # The result is written either way (the report says why); the exit code tells scripts not to use it.
    return EXIT_DATA if (data.get("verdict") or {}).get("level") == "do_not_use" else EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``handeyecal`` command; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    args.argv = argv
    from .errors import HandEyeError

    try:
        if args.command == "demo":
            return _run_demo(args)
        if args.command == "calibrate":
            return _run_calibrate(args)
        if args.command == "report":
            from .report import build_report

            path = build_report(args.dir)
            print(f"report: {path}")
            return EXIT_OK
        if args.command == "simulate":
            from .simulate.dataset import run_simulate

            return run_simulate(args)
    except HandEyeError as exc:
        print(f"handeyecal: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("handeyecal: interrupted", file=sys.stderr)
        return 130
    return EXIT_USAGE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
