"""The ``envmap-compare`` command line: parses arguments and dispatches to library functions.

Each command imports the library modules it runs when it runs (the edge of the program, so that
``--help`` and ``scene check`` start without loading Mitsuba); the library modules import each
other at the top. Bad input is reported as one line on stderr, without a traceback.

The options mean the same in every command that takes them: ``--method`` chooses what is measured
(rendered, listed), ``--plugin package.module:attr`` loads methods into the registry, ``--param``
sets parameters of the measured methods; ``report``, ``sweep`` and ``check`` share those, ``--quick``,
the ground-truth cache (``--cache``, ``--no-cache``) and the executor (``--workers``,
``--scheduler``, ``--timing``), declared once (:func:`_add_run_options`).

Exit codes
----------
0
    Success (``check``: every case passes).
1
    ``report`` and ``sweep``: some cases failed (rendering or scoring raised, twice); the rest is
    written and the failures are listed on stderr. ``report --strict``: also when a scene's claim
    is false or its two truths (Mitsuba, Cycles) disagree. ``check``: warnings only. ``fit``: a case scoring the method before or after failed.
2
    Bad input or usage (one line on stderr); ``scene check``: a file is invalid; ``check``: a case
    is past its fail level, or a case failed to render.
130
    Interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from envmap_core.backend import BackendUnavailable
from envmap_core.image_io import ImageError
from envmap_core.methods import MethodError
from envmap_core.resources import shipped_dir
from envmap_core.scene import SceneError
from envmap_core.shading import FRESNEL_MODES

from compare.errors import InputError

__all__ = ["main", "build_parser"]

_USER_ERRORS = (SceneError, ImageError, BackendUnavailable, InputError, MethodError)
REPO_SCENES = shipped_dir()   # the shipped scenes: the checkout's scenes/, or the installed package's copy


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and main returns 2) instead of usage text and exit."""

    def error(self, message):
        raise _UsageError(f"{self.prog}: {message} (see --help)")


def _version() -> str:
    from importlib import metadata
    try:
        return metadata.version("envmap-compare")
    except metadata.PackageNotFoundError:
        return "unknown"


def _add_plugins(parser):
    """--plugin, shared by every command that runs or lists cube-map methods."""
    parser.add_argument("--plugin", action="append", default=[], dest="plugins", metavar="MODULE:ATTR",
                        help="load the method(s) package.module:attr names into the registry first (repeatable); "
                             "they are then measured like the built-in ones, and --method names them")


def _add_methods(parser, *, many: bool, default: str = ""):
    """--method (what to measure, from the registry) and --param, then --plugin."""
    from envmap_core import methods as registry
    known = ", ".join(registry.names())
    choice = f"a registered name ({known}; a plug-in's once --plugin loaded it), or package.module:attr " \
             f"(short for --plugin package.module:attr --method <its name>)"
    if many:
        parser.add_argument("--method", action="append", default=None, metavar="METHOD", dest="methods",
                            help=f"measure this method (repeatable; {default}): {choice}")
    else:
        parser.add_argument("--method", default="per_pixel_eye", metavar="METHOD",
                            help=f"the cube-map method (default: %(default)s): {choice}")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="a method parameter, e.g. --param linear_steps=32 (every measured method that "
                             "declares it) or --param distance_map.linear_steps=32 (that one method); repeatable; "
                             "`envmap-compare methods` lists them")
    _add_plugins(parser)


def _add_cache(parser):
    """--cache and --no-cache: every command that renders a ray-traced reference."""
    parser.add_argument("--cache", type=Path, default=None, metavar="DIR",
                        help="the ground-truth cache folder, one every worker can read (default $ENVMAP_CACHE "
                             "or .cache/groundtruth)")
    parser.add_argument("--no-cache", action="store_true",
                        help="neither read nor write the ground-truth cache (nor, for report, the case cache)")


def _add_run_options(parser, *, quick: str, methods: str):
    """The options report, sweep and check share: what to measure (--method, --param, --plugin), --quick,
    the ground-truth cache and where the cases run (--workers or --scheduler, --timing)."""
    parser.add_argument("--quick", action="store_true", help=quick)
    _add_methods(parser, many=True, default=methods)
    _add_cache(parser)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, default=None, metavar="N",
                       help="run the cases on a local Dask cluster of N worker processes (default: serially here)")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the cases on an existing Dask cluster, e.g. tcp://10.0.0.5:8786 "
                            "(started with `dask scheduler` and `dask worker ADDRESS`)")
    parser.add_argument("--timing", choices=("exclusive", "shared"), default="exclusive",
                        help="with workers: run each timed case alone (exclusive) or side by side, marked as "
                             "measured under load (shared) (default: %(default)s); only report times cases, "
                             "sweep and check score untimed renders")


def _subcommand(commands, name, help, epilog):
    return commands.add_parser(name, help=help, description=help[0].upper() + help[1:] + ".", epilog=epilog,
                               formatter_class=argparse.RawDescriptionHelpFormatter)


def _examples(*lines: str) -> str:
    """An epilog's ``examples:`` section: one command line each, every one run by tests/test_cli_help.py
    (in a folder holding ``scenes/`` and the plug-in module ``my_methods.py``)."""
    return "examples:\n" + "".join(f"  envmap-compare {line}\n" for line in lines)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="envmap-compare", description="How far is environment mapping from ray tracing?",
                     epilog=_examples("report --quick scenes/flat_mirror.toml",
                                      "render scenes/flat_mirror.toml --method box_projected -o out.png",
                                      "methods"),
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    scene = _subcommand(commands, "scene", "validate, print or export scene files",
                        _examples("scene check scenes/*.toml", "scene dump scenes/glass_sphere.toml",
                                  "scene export --mitsuba out/ scenes/glass_sphere.toml",
                                  "scene export --gltf out/ scenes/flat_mirror.toml"))
    scene_commands = scene.add_subparsers(dest="scene_command", required=True, metavar="ACTION")
    check = scene_commands.add_parser("check", help="validate scene files (one line per file; exit 2 if one is bad)")
    check.add_argument("files", nargs="+", type=Path, metavar="FILE", help="scene files (TOML)")
    dump = scene_commands.add_parser("dump", help="print the fully resolved scene as TOML")
    dump.add_argument("file", type=Path, metavar="FILE", help="a scene file (TOML)")
    export = scene_commands.add_parser("export", help="write the ground-truth scene as a Mitsuba 3 XML file "
                                                      "with its meshes and textures, or as glTF 2.0 with its "
                                                      "environment's faces")
    target = export.add_mutually_exclusive_group(required=True)
    target.add_argument("--mitsuba", type=Path, metavar="DIR",
                        help="folder for <scene>.xml, meshes/ and textures/ (created if missing)")
    target.add_argument("--gltf", type=Path, metavar="DIR",
                        help="folder for <scene>.gltf, .bin, <scene>/ (textures, the six linear EXR faces) and "
                             "<scene>.environment.json (their cube-face convention, box, exposure); created if "
                             "missing; a material glTF cannot express (a mix) is refused")
    export.add_argument("--spp", type=int, default=None,
                        help="--mitsuba: samples per pixel of the path integrator written into the file "
                             "(default 1024)")
    export.add_argument("file", type=Path, metavar="FILE", help="a scene file (TOML)")

    methods = _subcommand(commands, "methods", "list the registered cube-map methods with their parameters",
                          _examples("methods", "methods --json", "methods --method distance_map",
                                    "methods --plugin my_methods:MINE"))
    methods.add_argument("--json", action="store_true", help="print JSON instead of a table")
    methods.add_argument("--method", action="append", default=None, dest="methods", metavar="METHOD",
                         help="list this method only (repeatable; default: every registered one)")
    _add_plugins(methods)

    render = _subcommand(commands, "render", "render a scene with a cube-map method",
                         _examples("render scenes/flat_mirror.toml --method per_pixel_eye -o out.png",
                                   "render scenes/glass_sphere.toml --fresnel schlick --ss 2 -o out.exr",
                                   "render scenes/flat_mirror.toml --method distance_map --param linear_steps=32 "
                                   "-o steps.png",
                                   "render scenes/flat_mirror.toml --plugin my_methods:MINE --method mine -o mine.png"))
    render.add_argument("scene", type=Path, help="the scene file (TOML)")
    _add_methods(render, many=False)
    render.add_argument("--fresnel", default="exact", choices=FRESNEL_MODES,
                        help="reflection against refraction on glass (default: %(default)s)")
    render.add_argument("--ss", type=int, default=1, help="sub-pixel grid, ss x ss samples per pixel (default: 1)")
    render.add_argument("-o", "--output", type=Path, required=True,
                        help="the image: .exr (linear float) or .png (8-bit sRGB)")

    score = _subcommand(commands, "score", "score an image any renderer made at a scene's camera against the "
                                           "scene's truth, as the report scores a method",
                        "The image: linear float RGB OpenEXR at the scene's camera.resolution, row 0 the top "
                        "(scenes/README.md, \"Scoring an outside renderer\").\n\n"
                        + _examples("score scenes/glass_sphere.toml out.exr --quick --label my_engine --out score/",
                                    "score scenes/glass_sphere.toml out.exr --quick --json"))
    score.add_argument("scene", type=Path, help="the scene file (TOML)")
    score.add_argument("image", type=Path, help="the image (.exr, linear float RGB, the scene's resolution)")
    score.add_argument("--label", default=None, help="the image's name in the page and the JSON (default: the "
                                                      "file's stem)")
    score.add_argument("--out", type=Path, default=None, metavar="DIR",
                       help="write the page there: DIR/index.html with the image, the reference and the error maps "
                            "(default: no page)")
    score.add_argument("--json", action="store_true", help="print the scores as JSON instead of a line")
    score.add_argument("--quick", action="store_true", help="the report's quick settings (its reference grid); "
                                                            "else its full ones")
    _add_cache(score)

    fit = _subcommand(commands, "fit", "fit a method's continuous inputs to a scene's truth by gradient descent "
                                       "and score it before and after",
                      "Fitted: box_projected and glossy_box, the proxy box (proxy_center, proxy_half_size; from "
                      "--param, default the environment's box); refract_thin, its thickness. Adam with a cosine "
                      "schedule on the masked MSE of linear RGB against the scene's truth; the scores are the "
                      "report's (psnr_masked, ...). --texels fits the cube map's texels instead, the method's "
                      "lookup fixed (constant_eye, per_pixel_eye, box_projected): conjugate gradients with a "
                      "smoothness prior, scored from the scene's camera and from a held-out one orbited 8 "
                      "degrees about its target (the texel ceiling).\n\n"
                      + _examples("fit scenes/room_offset.toml --method box_projected --param proxy_center=0.3,0,0 "
                                  "--quick",
                                  "fit scenes/room_furniture.toml --method box_projected --quick --steps 30 --json "
                                  "--out fit/",
                                  "fit scenes/flat_mirror.toml --method per_pixel_eye --texels --quick"))
    fit.add_argument("scene", type=Path, help="the scene file (TOML)")
    fit.add_argument("--method", required=True, metavar="METHOD",
                     help="the method to fit (box_projected, glossy_box, refract_thin, distance_map; with --texels "
                          "constant_eye, per_pixel_eye, box_projected), or package.module:attr")
    fit.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                     help="a parameter of the method as configured, where the fit starts (repeatable), e.g. "
                          "--param proxy_center=0.3,0,0")
    _add_plugins(fit)
    fit.add_argument("--steps", type=int, default=None, metavar="N",
                     help="Adam steps (default 250; 0: score only); with --texels, conjugate-gradient iterations "
                          "(default 20)")
    fit.add_argument("--rate", type=float, default=None, metavar="R",
                     help="the first learning rate, decayed along a cosine (default 0.06; "
                          "the centre's is R times the box's mean half size, in world units)")
    fit.add_argument("--texels", action="store_true",
                     help="fit the cube map's texels, the lookup fixed, and score them from a held-out camera "
                          "too (the texel ceiling)")
    fit.add_argument("--smoothness", type=float, default=None, metavar="W",
                     help="with --texels: the weight of the smoothness prior on the map's correction (default 0.3)")
    fit.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="write the fitted values and the scores before and after to DIR/fit.json and the "
                          "fit's page for the viewer, DIR/index.html with its images (--texels: DIR/texels.json, "
                          "the page and the fitted map, DIR/texels.exr)")
    fit.add_argument("--json", action="store_true", help="print the result as JSON instead of a summary")
    fit.add_argument("--quick", action="store_true", help="the report's quick settings (96 px, its reference grid); "
                                                          "else its full ones")
    _add_cache(fit)

    bench = _subcommand(commands, "bench", "time the cube-map renderer, write JSON",
                        _examples("bench --quick -o bench.json"))
    bench.add_argument("-o", "--output", type=Path, default=Path("reports/bench.json"),
                       help="the JSON file (default: %(default)s)")
    bench.add_argument("--quick", action="store_true", help="fewer sizes and frames")
    bench.add_argument("--gl-peer", type=Path, default=None,
                       help="path of the OpenGL reference renderer gl_peer.py, timed in the same run "
                            "(default $ENVMAP_GL_PEER)")

    groundtruth = _subcommand(commands, "groundtruth", "render a scene's ray-traced reference",
                              _examples("groundtruth scenes/flat_mirror.toml -o gt.exr",
                                        "groundtruth scenes/glass_sphere.toml --integrator path --spp 16 "
                                        "-o path.exr"))
    groundtruth.add_argument("scene", type=Path, help="the scene file (TOML)")
    groundtruth.add_argument("--integrator", choices=("deterministic", "path"), default=None,
                             help="deterministic: every specular branch, noise free; path: Mitsuba's path tracer "
                                  "(default: deterministic, or path for a scene with rough mirrors, which the "
                                  "deterministic integrator cannot render)")
    groundtruth.add_argument("--spp", type=int, default=None, help="samples per pixel (path)")
    groundtruth.add_argument("--sampler", choices=("independent", "ldsampler"), default=None,
                             help="the path integrator's sampler (default: independent; ldsampler, the "
                                  "scrambled low-discrepancy sequence the report's path-traced references use, "
                                  "takes a power of four as --spp)")
    groundtruth.add_argument("--ss", type=int, default=None, help="sub-pixel grid (deterministic)")
    groundtruth.add_argument("--variant", default=None, choices=("llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb"),
                             help="Mitsuba variant (default: llvm_ad_rgb)")
    _add_cache(groundtruth)
    groundtruth.add_argument("-o", "--output", type=Path, required=True, help="the image: .exr or .png")

    report = _subcommand(commands, "report", "accuracy report of every method against ray tracing, with the "
                                             "stability sweeps",
                         "With no SCENE: every shipped scene and sweep (long: minutes even with --quick).\n\n"
                         + _examples("report --quick scenes/flat_mirror.toml",
                                     "report --quick scenes/flat_mirror.toml --sweeps scenes/sweeps/offset.toml "
                                     "--workers 2",
                                     "report --quick scenes/glass_sphere.toml --method per_pixel_eye "
                                     "--method box_projected",
                                     "report --quick scenes/flat_mirror.toml --plugin my_methods:MINE"))
    report.add_argument("scenes", nargs="*", type=Path, metavar="SCENE",
                        help="scene files (default: every shipped scene)")
    report.add_argument("--out", type=Path, default=Path("reports/latest"),
                        help="the report folder (default: %(default)s)")
    report_sweeps = report.add_mutually_exclusive_group()
    report_sweeps.add_argument("--sweeps", nargs="+", type=Path, metavar="FILE", default=None,
                               help="sweep files to run into the report, with their files' methods (default: every "
                                    "shipped sweep when no SCENE is given, none otherwise)")
    report_sweeps.add_argument("--no-sweeps", action="store_true", help="leave the stability sweeps out")
    report.add_argument("--no-cycles", action="store_true",
                        help="leave the second truth out (Blender's Cycles against Mitsuba, one line per scene)")
    report.add_argument("--against-cycles", action="store_true",
                        help="also score every method against Cycles' truth: a column and whether the methods' "
                             "ranking holds against the other truth")
    report.add_argument("--strict", action="store_true",
                        help="exit 1 when a scene's claim ([[expect]] in its file) is false, or when Mitsuba's and "
                             "Cycles' truths of a scene disagree by more than their floors allow")
    _add_run_options(report, quick="small resolution and a short ladder, for CI",
                     methods="default: every registered one; the report's sweeps keep their files' methods")

    sweep = _subcommand(commands, "sweep", "parameter sweeps with failure curves",
                        _examples("sweep scenes/sweeps/ior.toml --quick",
                                  "sweep scenes/sweeps/offset.toml --quick --method per_pixel_eye "
                                  "--method box_projected --workers 2",
                                  "sweep scenes/sweeps/linear_steps.toml --quick --param secant_steps=4"))
    sweep.add_argument("files", nargs="+", type=Path, metavar="FILE", help="sweep files (TOML)")
    sweep.add_argument("--out", type=Path, default=Path("reports/sweeps"),
                       help="the sweep report folder (default: %(default)s)")
    _add_run_options(sweep, quick="the files' [quick] settings: few points, small images",
                     methods="default: each file's methods; given, they replace every file's, and a sweep of "
                             "params.NAME refuses a method that does not declare NAME")

    regress = _subcommand(commands, "check", "fail when a method regresses below the thresholds",
                          "exit codes: 0 pass, 1 warnings only, 2 a case failed (or bad input)\n\n"
                          + _examples("check --quick scenes/flat_mirror.toml",
                                      "check --quick --update --thresholds mine.toml scenes/flat_mirror.toml "
                                      "--method per_pixel_eye --method my_methods:MINE",
                                      "check --quick --thresholds mine.toml scenes/flat_mirror.toml "
                                      "--plugin my_methods:MINE"))
    regress.add_argument("scenes", nargs="*", type=Path, metavar="SCENE",
                         help="scene files (default: every shipped scene)")
    regress.add_argument("--thresholds", type=Path, default=None, metavar="FILE",
                         help="the baseline (default: the shipped one, reports/thresholds.toml of the checkout or "
                              "the installed package's copy; --update outside a checkout needs a FILE)")
    regress.add_argument("--json", action="store_true", help="print the result as JSON")
    regress.add_argument("--update", action="store_true",
                         help="rewrite the thresholds from measurements (with SCENEs: only those scenes' entries, "
                              "the others kept)")
    regress.add_argument("--out", type=Path, default=Path("reports/check"),
                         help="where the diff images of failing cases go (default: %(default)s)")
    _add_run_options(regress, quick="the report's quick settings (the shipped baseline's)",
                     methods="measured besides the methods the baseline names, which always are; with --update "
                             "only these, default every registered one")
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as error:
        print(error, file=sys.stderr)
        return 2
    except _USER_ERRORS as error:        # the help texts list the registry: an installed plug-in that fails
        print(f"envmap-compare: {error}", file=sys.stderr)
        return 2
    try:
        _load_plugins(getattr(args, "plugins", ()))
        return _DISPATCH[args.command](args)
    except _USER_ERRORS as error:
        print(f"envmap-compare: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("envmap-compare: interrupted", file=sys.stderr)
        return 130


# ---------------------------------------------------------------------------- shared pieces

def _load_plugins(references) -> None:
    """Register the methods of every ``--plugin package.module:attr``."""
    from envmap_core import methods as registry
    for reference in references:
        try:
            registry.load_method(reference)
        except registry.MethodError as error:     # the registry names the flag it knows, --method
            raise registry.MethodError(str(error).replace(f"--method {reference}", f"--plugin {reference}", 1)) \
                from None


def _chosen_methods(names, assignments_text, *, default_all: bool = True, base=None):
    """The MethodSpecs of ``--method`` (names or module:attr) with ``--param`` applied; None for the
    default set when neither is given and ``default_all``. Without ``--method`` the methods are
    ``base`` (MethodSpecs; default: every registered one)."""
    from envmap_core import methods as registry
    assignments = registry.parse_assignments(assignments_text)
    if not names and not assignments and default_all:
        return None
    if names:
        chosen = list({m.name: registry.spec(m) for m in map(registry.get, names)}.values())
    else:
        chosen = [registry.spec(m) for m in (base if base is not None else registry.names())]
    by_name = {m.name: m for m in chosen}
    for target in assignments:
        if target is not None and target not in by_name:
            raise registry.MethodError(f"--param {target}.…: {target!r} is not among the chosen methods "
                                       f"({', '.join(by_name)})")
    for name in assignments.get(None, {}):
        if not any(name in m.param_dict() for m in chosen):
            raise registry.MethodError(f"--param {name}: no chosen method declares it "
                                       f"({', '.join(by_name)}; see `envmap-compare methods`)")
    specs = []
    for method in chosen:
        params = {k: v for k, v in assignments.get(None, {}).items() if k in method.param_dict()}
        params.update(assignments.get(method.name, {}))
        specs.append(registry.spec(method, params))
    return tuple(specs)


def _measuring(sweeps, args) -> list:
    """Each sweep measuring ``--method`` (in place of its file's methods) with ``--param`` applied."""
    import dataclasses
    from envmap_core import methods as registry
    if not args.methods and not args.param:
        return list(sweeps)
    out = []
    for s in sweeps:
        try:
            chosen = _chosen_methods(args.methods, args.param, base=s.methods)
        except registry.MethodError as error:
            raise InputError(f"{s.path.name}: {error}") from None
        swept = s.method_parameter
        for method in chosen:
            if swept and swept not in method.param_dict():
                raise InputError(f"{s.path.name}: --method {method.name}: it does not declare {swept}, the "
                                 f"parameter this sweep varies")
        out.append(dataclasses.replace(s, methods=chosen))
    return out


def _executor(args):
    from compare.engine.executors import make_executor
    return make_executor(workers=args.workers, scheduler=args.scheduler)


def _cache_dir(args) -> Path | None:
    """``--cache`` made absolute (None: the library's default, ``$ENVMAP_CACHE`` or ``.cache/groundtruth``)."""
    return None if args.cache is None else args.cache.resolve()


# ---------------------------------------------------------------------------- commands

def _cmd_scene(args) -> int:
    from envmap_core.scene import dump_scene, load_scene
    if args.scene_command == "dump":
        sys.stdout.write(dump_scene(load_scene(args.file)))
        return 0
    if args.scene_command == "export":
        return _cmd_scene_export(args)
    failures = 0
    for path in args.files:
        try:
            scene = load_scene(path)
        except SceneError as error:
            print(f"envmap-compare: {error}", file=sys.stderr)
            failures += 1
        else:
            print(f"{path}: ok ({len(scene.objects)} objects, {scene.environment.kind} environment)")
    return 2 if failures else 0


def _cmd_scene_export(args) -> int:
    from envmap_core.scene import load_scene

    if args.gltf is not None:
        return _cmd_scene_export_gltf(args)
    from compare.truth.export import export_scene
    from compare.truth.groundtruth import DEFAULT_SPP
    if args.mitsuba.exists() and not args.mitsuba.is_dir():
        raise InputError(f"scene export: --mitsuba {args.mitsuba}: not a folder")
    scene = load_scene(args.file)
    target = export_scene(scene, args.mitsuba, spp=DEFAULT_SPP if args.spp is None else args.spp)
    print(f"scene export: {target}")
    return 0


def _cmd_scene_export_gltf(args) -> int:
    from envmap_core.scene import load_scene

    from compare.engines.gltf import export_gltf
    if args.spp is not None:
        raise InputError("scene export: --spp is a setting of the Mitsuba file (--mitsuba), not of glTF")
    if args.gltf.exists() and not args.gltf.is_dir():
        raise InputError(f"scene export: --gltf {args.gltf}: not a folder")
    written = export_gltf(load_scene(args.file), args.gltf)
    print(f"scene export: {written.gltf} (environment: {written.environment})")
    return 0


def _cmd_methods(args) -> int:
    import json
    from envmap_core import methods as registry
    listed = registry.methods() if args.methods is None else \
        tuple({m.name: m for m in map(registry.get, args.methods)}.values())
    if args.json:
        print(json.dumps([m.to_dict() for m in listed], indent=2))
        return 0
    for method in listed:
        origin = method.source or method.family or "registered"
        print(f"{method.name}  [{origin}; changes {', '.join(method.materials)}"
              f"{'; needs ' + ', '.join(sorted(method.needs)) if method.needs else ''}]")
        print(f"    {method.description}")
        for p in method.params:
            print(f"    --param {p.name}={p.default!r:<10} {p.describe_range()}: {p.description}")
    return 0


def _cmd_render(args) -> int:
    import os
    from envmap_core.image_io import write_image
    from envmap_core.render import check_method, render
    from envmap_core.scene import load_scene
    (chosen,) = _chosen_methods([args.method], args.param, default_all=False)
    try:
        check_method(chosen, args.fresnel, args.ss)
    except ValueError as error:
        raise InputError(f"render: {error}") from None
    suffix = args.output.suffix.lower()
    if suffix not in (".exr", ".png"):
        raise InputError(f"render: {args.output}: unknown output format {suffix or '(no extension)'!r} "
                         "(expected .exr or .png)")
    folder = args.output.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise InputError(f"render: {args.output}: cannot write there (no such writable folder {str(folder)!r})")
    scene = load_scene(args.scene)
    result = render(scene, method=chosen, ss=args.ss, fresnel=args.fresnel)
    write_image(args.output, result.image)
    print(f"render: {args.output} ({chosen.label}, ss {args.ss}, {1e3 * result.timings['total']:.0f} ms)")
    return 0


def _cmd_score(args) -> int:
    import json
    from compare import pages
    from compare.api import score_image
    from compare.engine.selection import FULL, QUICK
    from compare.engines.page import score_document, write_score_page
    if not args.image.is_file():
        raise InputError(f"{args.image}: no such image file")
    settings = QUICK if args.quick else FULL
    label = args.label or args.image.stem
    results = score_image(args.scene, args.image, settings, label=label, use_cache=not args.no_cache,
                          cache_dir=_cache_dir(args))
    (result,) = results.results
    name = "QUICK" if args.quick else "FULL"
    if result.error:
        print(f"envmap-compare: failed: {result.case.id}: {result.error}", file=sys.stderr)
        return 1
    index = write_score_page(result, args.out, settings=name) if args.out is not None else None
    if args.json:
        print(json.dumps(pages.json_safe(score_document(result, settings=name)), indent=2, allow_nan=False))
    else:
        s = result.scores
        print(f"score: {label} on {result.case.scene.name} ({name}): masked PSNR {s['psnr_masked']:.2f} dB, "
              f"SSIM {s['ssim_masked']:.4f}, FLIP {s['flip_masked']:.4f}"
              + (f"; page {index}" if index is not None else ""))
    return 0


def _cmd_fit(args) -> int:
    import json
    from envmap_core.scene import load_scene
    from compare import fit
    from compare.engine.selection import FULL, QUICK
    (chosen,) = _chosen_methods([args.method], args.param, default_all=False)
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise InputError(f"fit: --out {args.out}: not a folder")
    if args.texels:         # the texel ceiling
        if args.rate is not None:
            raise InputError("fit: --rate: not with --texels (conjugate gradients take no learning rate)")
        run, document, line, write = fit.fit_texels, fit.texel_document, fit.format_texels, fit.write_texels
        options = {"steps": args.steps, "smoothness": args.smoothness}
    else:
        if args.smoothness is not None:
            raise InputError("fit: --smoothness: only with --texels")
        run, document, line, write = fit.fit_method, fit.fit_document, fit.format_fit, fit.write_fit
        options = {"steps": args.steps, "rate": args.rate}
    result = run(load_scene(args.scene), chosen, QUICK if args.quick else FULL,
                 **{k: v for k, v in options.items() if v is not None},
                 use_cache=not args.no_cache, cache_dir=_cache_dir(args))
    path = write(result, args.out) if args.out is not None else None
    if args.json:
        print(json.dumps(document(result), indent=2, allow_nan=False))
    else:
        print(line(result) + (f"; wrote {path} and the page {path.parent / 'index.html'}"
                              if path is not None else ""))
    failures = list(result.errors) if args.texels else \
        [point.error for point in (result.before, result.after, result.default) if point and point.error]
    for error in failures:
        print(f"envmap-compare: fit: a case failed: {error}", file=sys.stderr)
    return 1 if failures else 0


def _cmd_bench(args) -> int:
    import json
    from envmap_core.files import write_text
    from compare.bench import default_gl_peer, run_bench
    if args.gl_peer is not None and not args.gl_peer.is_file():
        raise InputError(f"bench: --gl-peer {args.gl_peer}: no such file")
    result = run_bench(quick=args.quick, gl_peer=args.gl_peer or default_gl_peer())
    args.output.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.output, json.dumps(result, indent=2) + "\n")
    print(f"bench: {args.output}")
    return 0


def _cmd_groundtruth(args) -> int:
    from envmap_core.image_io import write_image
    from envmap_core.scene import load_scene

    from compare.truth.cache import render_cached
    if args.output.suffix.lower() not in (".exr", ".png"):
        raise InputError(f"{args.output}: the output must be .exr (linear) or .png (sRGB)")
    from compare.engine.selection import has_rough_surfaces
    scene = load_scene(args.scene)
    if args.integrator is None:
        args.integrator = "path" if has_rough_surfaces(scene) else "deterministic"
    sampler = {} if args.sampler is None else {"sampler": args.sampler}
    result = render_cached(scene, integrator=args.integrator, ss=args.ss, spp=args.spp, **sampler,
                           variant=args.variant, cache=_cache_dir(args), use_cache=not args.no_cache)
    write_image(args.output, result.image)
    width, height = scene.camera.resolution
    source = "cached" if result.hit else f"{result.seconds:.2f} s"
    print(f"{args.output}: {width}x{height} {args.integrator} ground truth ({source})")
    return 0


def _in_ci() -> bool:
    """True under continuous integration (``CI`` set to true, 1 or yes, as CI services set it): there a
    method that cannot run (the web engines without Chromium) fails the report instead of a note."""
    return os.environ.get("CI", "").strip().lower() in ("true", "1", "yes")


def _cmd_report(args) -> int:
    import dataclasses
    from compare import study
    from compare.engine import selection
    settings = selection.QUICK if args.quick else selection.FULL
    settings = dataclasses.replace(settings, methods=_chosen_methods(args.methods, args.param), timing=args.timing)
    if args.no_cycles:
        settings = dataclasses.replace(settings, cycles_spp=None)
    elif args.against_cycles:
        settings = dataclasses.replace(settings, against_cycles=True)
    scenes = selection.scene_files(args.scenes, scenes_dir=REPO_SCENES)
    if args.no_sweeps or (args.scenes and not args.sweeps):
        sweeps = []
    else:
        sweeps = selection.sweep_files(args.sweeps or (), sweeps_dir=REPO_SCENES / "sweeps")
    with _executor(args) as executor:
        outcome = study.write_report(scenes, args.out, settings=settings, use_cache=not args.no_cache,
                                      cache_dir=_cache_dir(args), sweep_paths=sweeps, executor=executor,
                                      require_every_method=_in_ci(), require_cycles=_in_ci(),
                                      reuse_cases=not args.no_cache)   # all validated before rendering
    for line in outcome.failed:
        print(f"envmap-compare: failed: {line}", file=sys.stderr)
    for line in outcome.false_claims:
        print(f"envmap-compare: false claim: {line}", file=sys.stderr)
    for line in outcome.flagged:
        print(f"envmap-compare: flagged: {line}", file=sys.stderr)
    print(f"report: {outcome.index}" + (f" ({len(outcome.failed)} cases failed)" if outcome.failed else "")
          + (f" ({len(outcome.false_claims)} claims false)" if outcome.false_claims else "")
          + (f" ({len(outcome.flagged)} scenes flagged: the two truths disagree)" if outcome.flagged else ""))
    if outcome.profile is not None:
        print(outcome.profile.line(), file=sys.stderr)
    return outcome.strict_exit_code() if args.strict else outcome.exit_code


def _cmd_sweep(args) -> int:
    from compare import study
    from compare.sweeps import sweep
    from compare.sweeps import page as sweep_report
    sweeps = _measuring(sweep.load_sweeps(args.files), args)   # every file and point validated first
    with _executor(args) as executor:
        outcome = study.run_sweeps(sweeps, quick=args.quick, executor=executor, use_cache=not args.no_cache,
                                   cache_dir=_cache_dir(args))
    index = sweep_report.write_sweep_report(outcome.results, args.out)
    for line in outcome.failed:
        print(f"envmap-compare: failed: {line}", file=sys.stderr)
    print(f"sweep: {index}")
    return 1 if outcome.failed else 0


def _cmd_check(args) -> int:
    import json

    from compare.baseline import calibration, check
    from compare.baseline import thresholds as baseline
    methods = _chosen_methods(args.methods, args.param) or ()
    path = args.thresholds or baseline.shipped_thresholds(for_writing=args.update)
    if args.update:
        with _executor(args) as executor:
            thresholds = calibration.calibrate(quick=args.quick, scene_paths=args.scenes or None,
                                               scenes_dir=REPO_SCENES, executor=executor, methods=methods or None,
                                               use_cache=not args.no_cache, cache_dir=_cache_dir(args))
        if (args.scenes or methods) and Path(path).is_file():   # restricted: the other entries stay as they are
            thresholds = calibration.merge_scenes(baseline.load_thresholds(path), thresholds,
                                                  methods=[m.label for m in methods] or None)
        baseline.write_thresholds(thresholds, path)
        sys.stdout.write(calibration.format_calibration(thresholds))
        print(f"wrote {path}")
        return 0
    thresholds = baseline.load_thresholds(path)   # a malformed file stops here, before rendering
    with _executor(args) as executor:
        result = check.run_check(thresholds, quick=args.quick, out_dir=args.out, scene_paths=args.scenes or None,
                                 scenes_dir=REPO_SCENES, executor=executor, methods=methods,
                                 use_cache=not args.no_cache, cache_dir=_cache_dir(args))
    if args.json:
        print(json.dumps(check.result_to_json(result), indent=2))
    else:
        sys.stdout.write(check.format_table(result))
    return result.exit_code


_DISPATCH = {"scene": _cmd_scene, "methods": _cmd_methods, "render": _cmd_render, "score": _cmd_score,
             "fit": _cmd_fit, "bench": _cmd_bench,
             "groundtruth": _cmd_groundtruth, "report": _cmd_report, "sweep": _cmd_sweep,
             "check": _cmd_check}

if __name__ == "__main__":
    sys.exit(main())
