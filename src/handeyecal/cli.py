"""Command line: ``handeyecal demo | calibrate | batch | report | plan | simulate | config-help``.

A thin layer: it parses arguments, calls library functions and maps typed errors to exit codes and one clear line
(0 success, 2 usage or configuration error, 3 data not usable; ``batch`` also 4: drift beyond the threshold).
Heavy imports happen after argument parsing so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .batch import BatchResult

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_DATA = 3
_BLAS_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")  # numpy's and scipy's BLAS (see main)


def _parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The command line's parser; given ``argv``, the ``simulate`` options are added only when its command is
    ``simulate`` (they come from :mod:`handeyecal.simulate.dataset`, whose imports every other command would pay
    for nothing)."""
    from ._version import __version__

    p = argparse.ArgumentParser(
        prog="handeyecal",
        description="Robot hand-eye calibration. Exit codes: 0 success (verdict good or usable), 2 usage or "
        "configuration error, 3 data not usable (an error in the data, or a verdict of 'do not use').",
    )
    p.add_argument("--version", action="version", version=f"handeyecal {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser(
        "calibrate", help="calibrate from a dataset config (reference: handeyecal config-help)",
        description="Calibrate from a dataset config YAML file. The config's keys, pose file formats and units: "
        "'handeyecal config-help' prints the reference (shipped with the package as handeyecal/data/config.md).",
    )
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

    b = sub.add_parser(
        "batch", help="calibrate many datasets on Dask workers: one summary, an index page, drift alerts",
        description="Calibrate many dataset configs, each exactly as 'handeyecal calibrate CONFIG --out "
        "OUT/<name>' would (name: the config's stem, or its folder's name for config.yaml; made unique), one "
        "dataset per task on dask.distributed: local worker processes by default, or the cluster of --scheduler "
        "(its workers must see the configs, images and OUT under the same paths). A dataset that fails is "
        "reported and the others go on. Writes OUT/summary.csv and OUT/summary.json (per config: status, "
        "verdict, X as translation m and quaternion wxyz, 1-sigma per axis deg/mm, median held-out error, views "
        "used, seconds, error message) and OUT/index.html linking each report. With --previous, the move of each "
        "dataset's X since that batch (same name), in degrees, mm and sigmas of both runs' covariances (the "
        "Gaussian sigma with the chance of the 6-dof Mahalanobis distance), flagged DRIFT beyond --drift-sigma.",
        epilog="Exit codes: 0 every dataset calibrated with verdict good or usable and no drift; 3 a dataset "
        "failed or has verdict 'do not use'; 4 all usable but an X drifted beyond --drift-sigma; 2 usage error.",
    )
    b.add_argument("configs", nargs="+", metavar="CONFIG", help="dataset config YAML files")
    b.add_argument("--out", required=True, help="output folder: OUT/<name>/ per dataset, summary and index.html")
    b.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: one per core, at most one per dataset)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler (for example tcp://10.0.0.5:8786) to run on instead")
    b.add_argument("--previous", default=None, metavar="DIR",
                   help="the OUT folder of an earlier batch: report how far each dataset's X moved since then")
    b.add_argument("--drift-sigma", type=float, default=3.0, metavar="Z",
                   help="flag a move beyond Z equivalent Gaussian sigmas as DRIFT (default: %(default)s)")
    b.add_argument("--no-report", action="store_true", help="do not write each dataset's report.html")
    b.add_argument("--force", action="store_true", help="as calibrate --force, for every dataset")
    b.add_argument("--quiet", action="store_true", help="print nothing but errors")

    sub.add_parser("config-help", help="print the dataset config reference (every key, pose format and unit)",
                   description="Print the dataset config reference (Markdown), shipped with the package.")

    r = sub.add_parser("report", help="rebuild DIR/report.html from DIR/result.json and the cached detections")
    r.add_argument("dir", help="an output folder of 'handeyecal calibrate'")

    d = sub.add_parser("demo", help="calibrate the embedded simulated demo dataset and compare with its ground truth")
    d.add_argument("--out", default="handeyecal-demo", help="output folder (default: ./handeyecal-demo)")
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.add_argument("--quiet", action="store_true", help="print nothing but errors")

    pl = sub.add_parser(
        "plan", help="propose flange poses that minimise the predicted error of X (or the next best one)",
        description="Propose N flange poses from a rough setup (the config's setup, target, camera, robot_poses "
        "layout and plan: block; 'handeyecal config-help', section plan) that minimise the predicted error of the "
        "hand-eye transform X, subject to the target in view, not too oblique, in the focus range, reachable and no "
        "two poses nearly equal; written in the robot_poses layout (or --format) with the predicted one-sigma of X "
        "in the first lines. With --next the config is a partial dataset (images and the poses taken): the one pose "
        "that lowers the predicted error most, and whether more poses still help.",
    )
    pl.add_argument("config", help="config YAML with a plan: block")
    pl.add_argument("--views", type=int, default=None, metavar="N", help="number of poses to plan")
    pl.add_argument("--next", action="store_true", help="propose the next best pose for the dataset taken so far")
    pl.add_argument("--out", required=True, help="pose file to write (a sidecar OUT.plan.json has the details)")
    pl.add_argument("--format", default=None, metavar="FORMAT",
                    help="write in this layout instead of the config's robot_poses: a preset (ur, kuka, abb, fanuc) "
                    "or a format (matrix, xyz_quat = x y z qw qx qy qz, xyz_rotvec, xyz_euler = x y z + extrinsic "
                    "xyz angles in degrees), metres unless the preset says mm")
    pl.add_argument("--cache", default=None, metavar="DIR",
                    help="with --next: keep the detections in DIR (as calibrate's OUT/cache), so that the next run "
                    "detects only the images added")
    pl.add_argument("--seed", type=int, default=0, help="seed of the candidate sampling (default: %(default)s)")
    pl.add_argument("--quiet", action="store_true", help="print nothing but errors")

    sim = sub.add_parser("simulate", help="render a simulated dataset with exact ground truth (images, poses, config)")
    command = next((a for a in argv if not a.startswith("-")), None) if argv is not None else "simulate"
    if command == "simulate":
        from .simulate.dataset import add_simulate_arguments

        add_simulate_arguments(sim)
    return p


def config_reference() -> str:
    """The dataset config reference (Markdown), as shipped in the package (``handeyecal/data/config.md``)."""
    from importlib.resources import files

    return files("handeyecal").joinpath("data", "config.md").read_text(encoding="utf-8")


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
        for i, fail in sorted(truth.failures.items()):  # the views the simulator spoiled on purpose
            view = next((v for v in data["views"] if v["index"] == i), None)
            found = ("not used" if not view["used"] else "used anyway") if view is not None else "absent"
            print(f"  deliberate fault  view {i} ({truth.images[i]}) was spoiled on purpose by the simulator: "
                  f"{fail.get('detail') or fail['reason']}; the calibration: {found}")
        t_true = truth.X[:3, 3]
        print(f"  ground truth      {t_true[0]: .5f} {t_true[1]: .5f} {t_true[2]: .5f}  ({truth.X_name}, metres)")
        print(f"  error vs truth    rotation {err['rotation_deg']:.4f} deg, translation {err['translation_mm']:.3f} mm")
    return EXIT_OK


def _shown_path(path: str | Path) -> str:
    """A path for the terminal: relative to the working folder when under it, else absolute; normalised (no
    ``..``) either way, and never shortened."""
    import os

    plain = os.path.normpath(os.path.abspath(path))
    rel = os.path.relpath(plain)
    return plain if rel == ".." or rel.startswith(".." + os.sep) else rel


def _summary_findings(data: dict) -> list[dict]:
    """The errors and warnings of the checks, the leave-one-out validation, the agreement and the stability
    report, each once (the same code and message from two sources is one finding)."""
    val = data.get("validation") or {}
    seen: set[tuple[str, str]] = set()
    out = []
    for src in (data.get("checks") or {}, val.get("loo") or {}, val.get("agreement") or {}, val.get("stability") or {}):
        for f in src.get("findings", []):
            key = (f["code"], " ".join(f["message"].split()))
            if f["severity"] in ("error", "warning") and key not in seen:
                seen.add(key)
                out.append(f)
    return out


def _image_names(views: list[dict]) -> tuple[dict[int, str], str | None]:
    """Each view's image name for the summary, and the folder they are relative to when it is not the config's
    (:func:`handeyecal.pipeline.image_names`, as the findings name them)."""
    from .pipeline import image_names

    names, folder = image_names([v["image"] for v in views])
    return {v["index"]: n for v, n in zip(views, names, strict=True)}, folder


def _point_label(pt: dict) -> str:
    """What an ``uncertainty.points`` entry is, in words."""
    xyz = ", ".join(f"{v:.4g}" for v in pt["point_m"])
    frame = pt["given_frame"]
    what = pt.get("what")
    return f"({xyz}) m in {frame}" + (f" ({what})" if what else "")


def _pasteable_fixes(data: dict) -> tuple[str | None, list[str]]:
    """The config lines that apply the inversion check's correction (``checks.figures.inversion.corrected``), each
    a whole line to paste over the config's own: the config's ``robot_poses`` / ``target_poses`` block in flow
    style with ``invert`` toggled, and ``setup`` when the check found the other one. Returns the config file and
    the lines (none when the check corrected nothing, or the config cannot be read)."""
    import yaml

    corr = (((data.get("checks") or {}).get("figures") or {}).get("inversion") or {}).get("corrected") or {}
    path = (data.get("provenance") or {}).get("config")
    if not corr or not path:
        return None, []
    try:
        raw = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError):
        return path, []
    if not isinstance(raw, dict):
        return path, []
    lines = []
    for key, flag in (("robot_poses", "invert_robot"), ("target_poses", "invert_target")):
        if corr.get(flag) and isinstance(raw.get(key), dict):
            block = {**raw[key], "invert": not raw[key].get("invert", False)}
            lines.append(f"{key}: " + yaml.safe_dump(block, default_flow_style=True, width=1 << 20,
                                                     sort_keys=False).strip())
    if corr.get("setup") and corr["setup"] != raw.get("setup"):
        lines.append(f"setup: {corr['setup']}")
    return path, lines


def _print_summary(data: dict, out_dir: str | None = None) -> None:
    """Human summary of a result.json dictionary on stdout.

    Plain lines, never wrapped or cut at the console's width (``soft_wrap``: a piped run is not hard-wrapped at 80
    columns, and no file name is shortened); colour on a terminal only. Each finding is printed once: the
    verdict's reasons that restate a finding are shown with the finding, with its advice.
    """
    from rich.console import Console
    from rich.markup import escape

    from .export import verdict_details

    con = Console(highlight=False, soft_wrap=True)

    def say(text: str) -> None:
        con.print(text, soft_wrap=True)

    he = data["hand_eye"]
    say(f"[bold]{he['name']}[/bold] ({data['setup']}, method {data['method']}, "
        f"{data['n_used']} of {data['n_views']} views used)")
    if data.get("description"):
        say(f"  description       {escape(str(data['description']))}")
    for note in data.get("notes") or []:
        say(f"  note              {escape(note)}")
    images, folder = _image_names(data["views"])
    if folder:
        say(f"  images            in {escape(folder)} (outside the config's folder; names below relative to it)")
    findings = _summary_findings(data)
    codes = {f["code"] for f in findings}
    verdict = data.get("verdict")
    if verdict:
        colour = {"good": "green", "usable": "yellow", "do_not_use": "red"}.get(verdict["level"], "white")
        say(f"  verdict           [bold {colour}]{verdict['level'].upper().replace('_', ' ')}[/]")
        # the reasons that decided a verdict below "good" come first, findings among them (then not repeated below)
        deciding = {d.get("code") for d in verdict.get("details") or []
                    if verdict["level"] != "good" and d.get("grade") == verdict["level"]}
        findings = [f for f in findings if f["code"] not in deciding]
        for text, cause, advice in verdict_details(verdict, skip_codes=codes - deciding)[:4]:
            say(f"                    - {escape(text)}")
            if cause:
                say(f"                      likely cause: {escape(cause)}")
            if advice:
                say(f"                      what to do: {escape(advice)}")
    for f in findings:
        views = f" (views {', '.join(map(str, f['views']))})" if f.get("views") else ""
        mark = "red" if f["severity"] == "error" else "yellow"
        say(f"  [{mark}]! {f['code']}{views}[/]: {escape(f['message'])} -> {escape(f['advice'])}")
    config, fixes = _pasteable_fixes(data)
    if fixes:
        say(f"  fix               in {escape(_shown_path(config))}, replace the line{'s' if len(fixes) > 1 else ''} "
            "of the same key with:")
        for line in fixes:
            say(f"                    {escape(line)}")
    t = he["translation_m"]
    q = he["quaternion_wxyz"]
    say(f"  translation \\[m]   {t[0]: .5f} {t[1]: .5f} {t[2]: .5f}")
    say(f"  quaternion        wxyz {q[0]: .6f} {q[1]: .6f} {q[2]: .6f} {q[3]: .6f};  "
        f"xyzw (ROS) {q[1]: .6f} {q[2]: .6f} {q[3]: .6f} {q[0]: .6f}")
    r = data["residuals"]
    if r.get("rms_rotation_deg") is not None:
        over = f" (over the {r['n_views']} used views)" if r.get("n_views") is not None else ""
        say(f"  residuals (RMS)   rotation {r['rms_rotation_deg']:.3f} deg, "
            f"translation {r['rms_translation_mm']:.2f} mm{over}")
    st_info = data.get("streams")
    if st_info:  # continuous capture: the clock offset and the pairing
        off = st_info["offset"]
        rot_only = bool((off.get("fine") or {}).get("rotation_only"))
        how = (f"± {off['sigma_ms']:.3f} ms (estimated"
               + (" from the rotations only: the camera's translations are up to scale" if rot_only else "")
               + "; robot clock minus camera clock)" if off["source"] == "estimated" else "(given)")
        say(f"  clock offset      {off['value_ms']:.3f} ms {how}")
        term = off.get("x_uncertainty") or {}
        if term.get("included"):
            say(f"  offset in X       {100 * term['x_variance_share']:.0f} % of X's variance is the offset's "
                "uncertainty (included in X's sigmas)")
        say(f"  pairing           {st_info['n_keyframes']} keyframes of {st_info['camera']['n_samples']} camera "
            f"samples, {st_info['n_dropped']} dropped (result.json streams.dropped gives each reason)")
    val = data.get("validation") or {}
    loo = (val.get("loo") or {}).get("summary")
    if loo:
        say(f"  held-out views    median {loo['median_center_mm']:.2f} mm, {loo['median_rotation_deg']:.3f} deg "
            "(leave-one-view-out prediction error)")
    unc = (data.get("uncertainty") or {}).get(he["name"])
    if unc:
        st, sr = unc["sigma_translation_mm"], unc["sigma_rotation_deg"]
        src = (data.get("uncertainty") or {}).get("source", "noise model")
        say(f"  1-sigma           rotation {sr[0]:.3f} {sr[1]:.3f} {sr[2]:.3f} deg, "
            f"translation {st[0]:.2f} {st[1]:.2f} {st[2]:.2f} mm (per axis; {src})")
        own = unc.get("without_correlated_robot_error")
        if own:
            st, sr = own["sigma_translation_mm"], own["sigma_rotation_deg"]
            say(f"                    without the error the robot poses share: rotation {sr[0]:.3f} {sr[1]:.3f} "
                f"{sr[2]:.3f} deg, translation {st[0]:.2f} {st[1]:.2f} {st[2]:.2f} mm (the views' own noise; "
                "near the calibration poses the shared error partly cancels)")
    for c in (data.get("refinement") or {}).get("components") or []:  # the user's values (low-DOF robots)
        if c["source"] != "data":
            say(f"  from you          {c['name']} = {c['value_mm']:.3f} mm ({c['source']}"
                + (f", sigma {c['user_sigma_mm']:g} mm" if c.get("user_sigma_mm") is not None else "")
                + "); the other components from the data (result.json refinement.components)")
    stab = val.get("stability")
    if stab:
        mv = stab["largest_move"]
        name = images.get(mv["view"], f"view {mv['view']}")
        say(f"  stability         one view left out moves it at most {mv['translation_mm']:.2f} mm / "
            f"{mv['rotation_deg']:.3f} deg ({mv['sigma']:.2f} sigma, without {escape(name)}); jackknife "
            f"{stab['jackknife_over_model_sigma']['translation']:.2f}x the spread the model expects")
    for pt in (data.get("uncertainty") or {}).get("points", []):
        say(f"  point error       {pt['sigma_radial_mm']:.2f} mm RMS, {pt['radius95_mm']:.2f} mm at 95%: the "
            f"position error in {pt['error_frame']} of a point at {_point_label(pt)}, from the uncertainty of "
            f"{he['name']}")
    size = (data.get("refinement") or {}).get("target") or {}
    if size.get("estimated") and size.get("measured_size_mm") is not None:
        say(f"  target size       measured {size['measured_size_mm']:.3f} +- "
            f"{size['measured_size_sigma_mm']:.3f} mm (configured {size['configured_size_mm']:.3f} mm; "
            f"refine.target_scale: {size['mode']})")
    cs = (data.get("refinement") or {}).get("camera_scale")
    if cs:  # target poses up to scale: the estimated scale (measured units per metre)
        drift = (f"; drift {cs['log_drift']:+.4f} +- {cs['log_drift_sigma']:.4f} in log scale over the views, "
                 f"{cs['scale_last']:.6g} at the last" if cs.get("model") == "drift" else "")
        say(f"  camera scale      {cs['scale']:.6g} +- {cs['scale_sigma']:.2g} measured units per metre "
            f"(camera_motion_scale: {'drift' if drift else 'unknown'}{drift})")
    kin = (data.get("refinement") or {}).get("kinematics")
    if kin:
        parts = [f"j{j} {kin['joint_offsets_deg'][j - 1]:+.3f}+-{kin['joint_offsets_sigma_deg'][j - 1]:.3f}"
                 for j in kin["joints_estimated"]]
        say(f"  joint offsets     {', '.join(parts)} deg ({kin['model']}; estimated from the joint angles)")
        if kin.get("kinematic_model") == "dh":
            links = [p for p in kin["parameters"] if not p["name"].endswith(".offset")]
            big = sorted(links, key=lambda p: -abs(p["estimate"]) / p["sigma"])[:3]
            say(f"  DH parameters     {len(kin['parameters'])} estimated, {len(kin['held'])} held (absorbed by "
                f"X and Y or redundant), {kin['n_determined']} combinations determined by the data; largest: "
                + ", ".join(f"{p['name']} {p['estimate']:+.3f}+-{p['sigma']:.3f} {p['unit']}" for p in big))
    intr = data.get("intrinsics")
    if intr:
        rms = f", RMS {intr['rms_px']:.3f} px" if intr.get("rms_px") is not None else ""
        say(f"  intrinsics        {intr['source']} ({intr['model']}{rms})")
    failed = [v for v in data["views"] if not v["used"] or v["reason"]]
    if failed:
        say("  views not used or with warnings (view, image, why):")
        for v in failed:
            state = "used, warning" if v["used"] else "not used"
            say(f"    view {v['index']:<3} {escape(images[v['index']])}  {state}: {escape(v['reason'])}")
    if out_dir:
        shown = _shown_path(out_dir)
        say(f"  written to        {escape(str(Path(shown) / 'result.json'))} (+ exports)")
        report = Path(out_dir) / "report.html"
        if report.is_file():
            say(f"  report            {escape(_shown_path(report))}")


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


def _run_batch(args: argparse.Namespace) -> int:
    from .batch import run_batch

    res = run_batch(args.configs, args.out, workers=args.workers, scheduler=args.scheduler,
                    previous=args.previous, drift_threshold=args.drift_sigma, report=not args.no_report,
                    force=args.force, progress=not args.quiet, command=["handeyecal", *args.argv])
    if not args.quiet:
        _print_batch(res, args.previous is not None)
    for r in res.rows:
        if r["status"] != "ok":
            print(f"handeyecal: error: {r['name']} ({_shown_path(r['config'])}): {r['error']}", file=sys.stderr)
    return res.exit_code


def _print_batch(res: BatchResult, drift: bool) -> None:
    """One line per dataset, then where the summary is."""
    from rich.console import Console
    from rich.markup import escape

    con = Console(highlight=False, soft_wrap=True)
    colour = {"good": "green", "usable": "yellow", "do_not_use": "red"}
    width = max(len(r["name"]) for r in res.rows)
    for r in res.rows:
        if r["status"] != "ok":
            con.print(f"{escape(r['name']):<{width}}  [bold red]FAILED[/]       {escape(r['error'])}")
            continue
        lvl = r["verdict"] or "none"
        text = f"{escape(r['name']):<{width}}  [{colour.get(lvl, 'white')}]{lvl.upper().replace('_', ' '):<11}[/]"
        if r.get("sigma_tx_mm") is not None:
            st = max(r["sigma_tx_mm"], r["sigma_ty_mm"], r["sigma_tz_mm"])
            sr = max(r["sigma_rx_deg"], r["sigma_ry_deg"], r["sigma_rz_deg"])
            text += f"  1-sigma <= {st:.2f} mm, {sr:.3f} deg"
        if r.get("heldout_median_mm") is not None:
            text += f"; held-out {r['heldout_median_mm']:.2f} mm"
        text += f"; {r['n_used']}/{r['n_views']} views; {r['seconds']:.1f} s"
        if drift and r.get("drift"):
            d = r["drift"]
            if r.get("drift_rotation_deg") is not None:
                sig = "" if r.get("drift_sigma") is None else f", {r['drift_sigma']:.1f} sigma"
                d = (f"[{'bold red' if d == 'DRIFT' else 'green'}]{d}[/] moved {r['drift_rotation_deg']:.3f} deg, "
                     f"{r['drift_translation_mm']:.2f} mm{sig}")
            text += f"; drift: {d}"
        con.print(text)
    c = res.counts()
    con.print(f"{c['datasets']} datasets in {res.seconds:.1f} s: {c['good']} good, {c['usable']} usable, "
              f"{c['do_not_use']} do not use, {c['error']} failed" + (f", {c['drift']} drifted" if drift else ""))
    con.print(f"summary: {escape(_shown_path(res.out_dir / 'summary.csv'))} (and summary.json); "
              f"index: {escape(_shown_path(res.out_dir / 'index.html'))}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``handeyecal`` command; returns the exit code.

    BLAS runs single-threaded unless the environment says otherwise (``OPENBLAS_NUM_THREADS``, ``MKL_NUM_THREADS``): the
    command's linear algebra is on small matrices (up to a few hundred rows), where BLAS threads only cost, and on
    a busy machine they stall: a threaded product of two 84 x 84 matrices took 8 ms instead of 30 us, the REML
    of the correlated robot error 1.7 s instead of 0.06 s (pumpkin). Takes effect when numpy is not yet loaded.
    """
    for var in _BLAS_THREAD_VARS:
        os.environ.setdefault(var, "1")
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser(argv).parse_args(argv)
    args.argv = argv
    from .errors import HandEyeError

    try:
        if args.command == "demo":
            return _run_demo(args)
        if args.command == "calibrate":
            return _run_calibrate(args)
        if args.command == "batch":
            return _run_batch(args)
        if args.command == "report":
            from .report import build_report

            path = build_report(args.dir)
            print(f"report: {path}")
            return EXIT_OK
        if args.command == "plan":
            from .plan import run_plan

            return run_plan(args)
        if args.command == "config-help":
            sys.stdout.write(config_reference())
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
