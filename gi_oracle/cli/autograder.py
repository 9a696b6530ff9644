"""gi-oracle autograder: course-platform kits that grade with this exact gi-oracle (docs/command_line.md §autograder).

  gi-oracle autograder gradescope (--scene SCENE --method M --image NAME [--width W --height H]
                                   [--spp N] [--seed S] [--min-spp X] [--no-metrics]
                                  | --check [--functions f1,f2] [--precision float32] [--strict] [--module NAME.py])
                                  [-o autograder.zip] [--points P] [--time-limit S] [--wheel FILE]
  gi-oracle autograder prairielearn (same choices) -o QUESTION_DIR [--docker-image NAME] [--title TEXT]

Gradescope gets a zip: `setup.sh` (Python where missing, then gi-oracle from the wheel inside the
zip, with its dependencies from PyPI), `run_autograder`, `kit_grader.py`, `kit.json`, a README, and
for an image assignment the scene files and the reference already rendered with every diagnosis
variant (cache/references), so no submission waits for the oracle. PrairieLearn gets a question
folder: `info.json` (externalGradingOptions: image, entrypoint, timeout), `question.html`, and
`tests/` holding the same grader with `run_grader`; beside it, QUESTION_DIR-grader-image/ holds the
Dockerfile and the wheel of its grading image (PrairieLearn grades without network, so gi-oracle
must be in the image). Their scripts honour AUTOGRADER_ROOT (default /autograder) and GRADE_ROOT
(default /grade) so a kit can be tried on a laptop first; gi-oracle there is $GI_ORACLE, else the
one setup.sh installed, else `gi-oracle` on PATH.

The reference is baked by the grading code itself: the oracle renders it and its variants into the
kit's cache, and the reference is then graded against itself by `gi-oracle grade` (which must pass:
a kit whose reference fails would fail every correct render). At grading time GI_ORACLE_CACHE
points at that cache, whose keys hold the scene file's hash, method, spp, seed and gi-oracle's
version; the wheel is this gi-oracle, so they match.
"""

import base64
import contextlib
import hashlib
import io
import json
import os
import shutil
import stat
import tempfile
import uuid
import zipfile
from importlib import resources
from pathlib import Path

from gi_oracle.methods import METHODS

from .errors import CheckFailed, UsageError

PLATFORMS = ("gradescope", "prairielearn")
CODE_FUNCTIONS = ("reflect", "refract", "intersect_sphere", "intersect_triangle", "shade_phong", "fresnel_dielectric")
TIME_LIMIT_S = 600.0  # per submission: a baked image kit grades in seconds, a code check in tens of seconds
KIT_FORMAT = "gi-oracle-kit"


def add_arguments(parser):
    parser.add_argument("platform", choices=PLATFORMS, help="the course platform the kit is for")
    kind = parser.add_mutually_exclusive_group(required=True)
    kind.add_argument("--scene", help="an image assignment: the scene file or bundled scene students render")
    kind.add_argument("--check", action="store_true", help="a code assignment: property-test the students' functions")
    image = parser.add_argument_group("image assignments (the grading options of `gi-oracle grade`)")
    image.add_argument("--method", choices=METHODS, default="whitted", help="method of the reference (default whitted)")
    image.add_argument("--image", metavar="NAME",
                       help="the file students hand in, by its stem: NAME.exr, NAME.png … are all accepted")
    image.add_argument("--width", type=int, help="the image size students render (default: the scene camera's)")
    image.add_argument("--height", type=int)
    image.add_argument("--spp", type=int, default=None, help="samples per pixel of the reference (default: grade's)")
    image.add_argument("--seed", type=int, default=0, help="seed of the reference (default 0)")
    image.add_argument("--min-spp", type=float, default=2.0,
                       help="least equivalent samples per pixel before an image is too noisy (default %(default)g)")
    image.add_argument("--no-metrics", action="store_true", help="skip SSIM, FLIP and ΔE2000 in the reports")
    code = parser.add_argument_group("code assignments (the options of `gi-oracle check`)")
    code.add_argument("--functions", metavar="f1,f2",
                      help=f"the functions graded (default: {', '.join(CODE_FUNCTIONS)}); a missing one scores 0")
    code.add_argument("--precision", choices=("float64", "float32"), default="float64")
    code.add_argument("--strict", action="store_true", help="require the robustness laws too")
    code.add_argument("--module", metavar="NAME.py",
                      help="the module's file name students hand in (default: the one .py file handed in)")
    parser.add_argument("-o", "--output", metavar="PATH",
                        help="gradescope: the zip (default autograder.zip); prairielearn: the question folder")
    parser.add_argument("--points", type=float, default=100.0, help="a full score (default %(default)g)")
    parser.add_argument("--time-limit", type=float, default=TIME_LIMIT_S, metavar="S",
                        help="seconds one submission may take before it scores 0 (default %(default)g)")
    parser.add_argument("--wheel", metavar="FILE.whl",
                        help="put this gi-oracle wheel in the kit instead of building one from the running gi-oracle")
    parser.add_argument("--docker-image", default=None, metavar="NAME",
                        help="prairielearn: the grading image info.json names (default gi-oracle-grader:VERSION)")
    parser.add_argument("--title", help="prairielearn: the question's title")


def run(args):
    from gi_oracle import __version__

    kind = "code" if args.check else "image"
    _check_options(args, kind)
    output = Path(args.output or ("autograder.zip" if args.platform == "gradescope" else ""))
    if args.platform == "prairielearn" and not args.output:
        raise UsageError("prairielearn: give -o QUESTION_DIR, the question folder to write")
    if not output.absolute().parent.is_dir():
        raise UsageError(f"-o {output}: the folder {output.absolute().parent} does not exist")
    if args.platform == "gradescope" and output.suffix.lower() != ".zip":
        raise UsageError(f"-o {output}: a Gradescope autograder is a .zip file")
    if args.platform == "prairielearn":
        for folder in (output, _image_folder(output)):
            if folder.exists() and (not folder.is_dir() or any(folder.iterdir())):
                raise UsageError(f"-o {output}: {folder} exists and is not an empty folder")

    with tempfile.TemporaryDirectory(prefix="gi-oracle-kit-") as tmp:
        kit = Path(tmp) / "kit"
        kit.mkdir()
        config = {"format": KIT_FORMAT, "version": 1, "gi_oracle": __version__, "platform": args.platform,
                  "kind": kind, "points": args.points, "time_limit": args.time_limit}
        config.update(_image_kit(args, kit) if kind == "image" else _code_kit(args))
        wheel = _wheel(args, Path(tmp) / "wheel")
        config["wheel"] = f"wheels/{wheel.name}"
        _write_kit(kit, config, wheel)
        if args.platform == "gradescope":
            _write_gradescope(kit, config, output)
            where = f"{output} ({output.stat().st_size / 2 ** 20:.1f} MiB)"
        else:
            image = _write_prairielearn(kit, config, output, args)
            where = f"{output}/ (grading image: {image}/)"
    print(f"wrote {where}: {_describe(config)}")
    return 0


def _check_options(args, kind):
    if not args.points > 0 or not args.time_limit > 0:
        raise UsageError("--points and --time-limit must be positive")
    image_only = {"image": args.image, "width": args.width, "height": args.height, "spp": args.spp,
                  "no-metrics": args.no_metrics or None}
    code_only = {"functions": args.functions, "strict": args.strict or None, "module": args.module,
                 "precision": None if args.precision == "float64" else args.precision}
    wrong = [k for k, v in (code_only if kind == "image" else image_only).items() if v is not None]
    if wrong:
        raise UsageError(f"--{wrong[0]} goes with {'--check' if kind == 'image' else '--scene'}")
    if kind == "image" and not args.image:
        raise UsageError("an image kit needs --image NAME, the file students hand in (e.g. --image render)")
    if args.platform == "gradescope" and (args.docker_image or args.title):
        raise UsageError("--docker-image and --title are for prairielearn")
    if args.wheel and not (Path(args.wheel).is_file() and args.wheel.endswith(".whl")):
        raise UsageError(f"--wheel {args.wheel}: no such wheel file")


def _describe(config):
    if config["kind"] == "image":
        return (f"image kit, {config['image']}.* graded against {config['scene']} by {config['method']}, "
                f"reference baked ({len(config['baked'])} files)")
    return f"code kit, {', '.join(config['functions'])} checked"


# --- Image assignments: the scene and its reference, baked -----------------------------------

def _stem(name):
    from .grade import IMAGE_EXTENSIONS

    name = Path(name).name
    if Path(name).suffix.lower() in IMAGE_EXTENSIONS:
        name = Path(name).stem
    if not name or name.startswith(".") or any(c in name for c in "/\\*?"):
        raise UsageError(f"--image {name!r}: give the file name students hand in, e.g. --image render")
    return name


def _image_kit(args, kit):
    from gi_oracle.benchmarks import grading
    from gi_oracle.scenes import load_scene
    from gi_oracle.scenes.loader import finite_max_depth, keep_schema_verdict

    from .grade import IMAGE_EXTENSIONS
    from .render import check_image_size

    check_image_size(args)
    if args.spp is not None and args.spp < 1:
        raise UsageError("--spp must be at least 1")
    stem = _stem(args.image)
    scene = _copy_scene(args.scene, kit / "scene", args.width, args.height)
    loaded = load_scene(scene)  # a SceneError (exit 2) names the field
    if args.method == "whitted":
        finite_max_depth(loaded, "whitted")
    grade_args = ["--seed", str(args.seed), "--min-spp", f"{args.min_spp:g}"]
    if args.spp is not None:
        grade_args += ["--spp", str(args.spp)]
    if args.no_metrics:
        grade_args.append("--no-metrics")
    baked = _bake(scene, args.method, grade_args, kit / "cache" / "references", args)
    keep_schema_verdict(scene, kit / "cache")  # grading then neither checks the scene again nor writes to the cache
    return {"image": stem, "extensions": list(IMAGE_EXTENSIONS), "scene": scene.relative_to(kit).as_posix(),
            "method": args.method, "width": loaded.width, "height": loaded.height, "grade_args": grade_args,
            "baked": baked}


def _copy_scene(scene, folder, width, height):
    """The scene file (and the meshes it names) in `folder`; the camera resized when asked."""
    from gi_oracle.scenes import resolve_scene_path
    from gi_oracle.scenes.loader import parse_json

    source = resolve_scene_path(scene)
    data = parse_json(source)
    folder.mkdir(parents=True)
    target = folder / source.name
    if width is None:
        shutil.copyfile(source, target)  # the teacher's own bytes
    else:
        if isinstance(data.get("camera"), dict):
            data["camera"]["width"], data["camera"]["height"] = width, height
        target.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    for shape in data.get("shapes", []) if isinstance(data.get("shapes"), list) else []:
        file = shape.get("file") if isinstance(shape, dict) else None
        if isinstance(file, str) and not Path(file).is_absolute():
            mesh = (source.parent / file).resolve()
            if mesh.is_file() and mesh.is_relative_to(source.parent.resolve()):
                (folder / file).parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(mesh, folder / file)
    return target


def _bake(scene, method, grade_args, cache, args):
    """Render the reference and every variant into `cache`, then grade the reference against
    itself with `gi-oracle grade` (whatever else it caches lands there too). Returns the cached files."""
    from gi_oracle.benchmarks import grading
    from gi_oracle.images import write_image

    from . import build_parser

    ref = grading.reference_provider(scene, method, None, spp=args.spp, seed=args.seed, cache=cache, progress=True)
    grading.require_information(ref, scene)
    variants = grading.scene_variants(scene, method, spp=args.spp, seed=args.seed, cache=cache)
    if variants is not None:
        for name in grading.VARIANTS:
            variants(name)
    with tempfile.TemporaryDirectory(prefix="gi-oracle-bake-") as tmp:
        image = Path(tmp) / "reference.exr"
        write_image(image, ref.rgb, variance=ref.variance, metadata={"spp": ref.spp or 1, "method": method})
        report = Path(tmp) / "self.json"
        grade = build_parser().parse_args(["grade", "--image", str(image), "--scene", str(scene), "--method", method,
                                           *grade_args, "--cache", str(cache), "--json", str(report)])
        with contextlib.redirect_stdout(io.StringIO()) as words:
            code = grade._run(grade)
        if code != 0:
            raise CheckFailed(f"the reference graded against itself fails ({json.loads(report.read_text())['score']:.0f}"
                              f"/100), so this kit would fail correct renders:\n{words.getvalue()}")
    return sorted(p.name for p in cache.iterdir())


# --- Code assignments -------------------------------------------------------------------------

def _code_kit(args):
    from .check import FUNCTIONS

    functions = list(CODE_FUNCTIONS)
    if args.functions is not None:
        functions = [f.strip() for f in args.functions.split(",") if f.strip()]
        unknown = [f for f in functions if f not in FUNCTIONS]
        if unknown or not functions:
            raise UsageError(f"--functions: unknown function {', '.join(unknown) or '(none given)'}; "
                             f"choose from {', '.join(FUNCTIONS)}")
    module = args.module
    if module is not None and (not module.endswith(".py") or "/" in module or module.startswith(".")):
        raise UsageError(f"--module {module!r}: give the file name students hand in, e.g. --module raytracer.py")
    check_args = ["--functions", ",".join(functions), "--precision", args.precision]
    if args.strict:
        check_args.append("--strict")
    return {"functions": functions, "module": module, "check_args": check_args}


# --- The wheel: this exact gi-oracle ---------------------------------------------------------

# docs/layout.md §Folders: the distribution's packages; each is walked on disk (its sub-packages and data files)
PACKAGES = ("gi_oracle", "gi_oracle.reference", "gi_oracle.validators", "gi_oracle.benchmarks", "gi_oracle.scenes")


def _wheel(args, folder):
    folder.mkdir(parents=True)
    if args.wheel:
        target = folder / Path(args.wheel).name
        shutil.copyfile(args.wheel, target)
        return target
    return build_wheel(folder)


def build_wheel(folder) -> Path:
    """A wheel of the running gi-oracle, built from its package files (an editable install's source
    tree or an installed wheel's files alike): the modules and data of every package, the metadata
    (dependencies, the `gi-oracle` command, the pytest plugin) of the installed distribution."""
    import importlib
    import importlib.metadata

    from gi_oracle import __version__

    # an installed dist-info first: a source tree's egg-info (found through the current folder) may be stale
    found = [d for d in importlib.metadata.distributions(name="gi-oracle") if d.version == __version__]
    found.sort(key=lambda d: d.read_text("METADATA") is None)
    dist = found[0] if found else None
    metadata = dist and (dist.read_text("METADATA") or dist.read_text("PKG-INFO"))
    if not metadata:
        raise UsageError(f"no installed metadata of gi-oracle {__version__} (the running one): reinstall it "
                         "(pip install -e .) or give --wheel FILE.whl")
    files = {}
    for package in PACKAGES:
        root = Path(importlib.import_module(package).__file__).parent
        prefix = Path(*package.split("."))
        for path in sorted(root.rglob("*")):
            rel = path.relative_to(root)
            if path.is_file() and "__pycache__" not in rel.parts and path.suffix not in (".pyc", ".pyo"):
                files.setdefault((prefix / rel).as_posix(), path)
    info = f"gi_oracle-{__version__}.dist-info"
    generated = {f"{info}/METADATA": metadata.encode(),
                 f"{info}/WHEEL": (b"Wheel-Version: 1.0\nGenerator: gi-oracle autograder\n"
                                   b"Root-Is-Purelib: true\nTag: py3-none-any\n"),
                 f"{info}/entry_points.txt": (dist.read_text("entry_points.txt") or "").encode(),
                 f"{info}/top_level.txt": b"gi_oracle\n"}
    wheel = folder / f"gi_oracle-{__version__}-py3-none-any.whl"
    record = []
    with zipfile.ZipFile(wheel, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in [(n, p.read_bytes()) for n, p in sorted(files.items())] + sorted(generated.items()):
            z.writestr(name, data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            record.append(f"{name},sha256={digest},{len(data)}")
        record.append(f"{info}/RECORD,,")
        z.writestr(f"{info}/RECORD", "\n".join(record) + "\n")
    return wheel


# --- Writing the kits ------------------------------------------------------------------------

def _template(name):
    return resources.files("gi_oracle.kits").joinpath(name).read_text(encoding="utf-8")


def _write_kit(kit, config, wheel):
    """What both platforms' kits hold: the grader, its configuration, the wheel."""
    (kit / "wheels").mkdir()
    shutil.copyfile(wheel, kit / config["wheel"])
    (kit / "kit_grader.py").write_text(_template("kit_grader.py"), encoding="utf-8")
    (kit / "kit.json").write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")


def _executable(path, text):
    path.write_text(text, encoding="utf-8")
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def _write_gradescope(kit, config, output):
    _executable(kit / "run_autograder", _template("run_autograder.sh"))
    _executable(kit / "setup.sh", _template("setup.sh").replace("@WHEEL@", config["wheel"]))
    (kit / "README.md").write_text(_gradescope_readme(config), encoding="utf-8")
    tmp = output.with_name(output.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for path in sorted(kit.rglob("*")):
            if path.is_file():
                info = zipfile.ZipInfo(path.relative_to(kit).as_posix(), date_time=(2020, 1, 1, 0, 0, 0))
                info.external_attr = (0o755 if os.access(path, os.X_OK) else 0o644) << 16
                info.compress_type = zipfile.ZIP_DEFLATED
                z.writestr(info, path.read_bytes())
    os.replace(tmp, output)


def _write_prairielearn(kit, config, output, args):
    from gi_oracle import __version__

    output.mkdir(exist_ok=True)
    tests = output / "tests"
    image_dir = _image_folder(output)
    wheel = Path(config["wheel"])
    image_dir.mkdir(exist_ok=True)
    shutil.copyfile(kit / wheel, image_dir / wheel.name)
    docker_image = args.docker_image or f"gi-oracle-grader:{__version__}"
    (image_dir / "Dockerfile").write_text(_template("Dockerfile").replace("@WHEEL@", wheel.name)
                                          .replace("@IMAGE@", docker_image), encoding="utf-8")
    shutil.rmtree(kit / "wheels")  # in the image, not in every grading job's tests folder
    config = dict(config, wheel=None)
    (kit / "kit.json").write_text(json.dumps(config, indent=2) + "\n", encoding="utf-8")
    shutil.copytree(kit, tests)
    _executable(tests / "run_grader", _template("run_grader.sh"))
    title = args.title or (f"Render {Path(config['scene']).stem} ({config['method']})" if config["kind"] == "image"
                           else "Ray-tracing functions")
    info = {"uuid": str(uuid.uuid4()), "title": title, "topic": "Rendering", "tags": ["gi-oracle"], "type": "v3",
            "singleVariant": True, "gradingMethod": "External",
            "externalGradingOptions": {"enabled": True, "image": docker_image, "entrypoint": "/grade/tests/run_grader",
                                       "timeout": int(config["time_limit"]) + 30}}
    (output / "info.json").write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
    (output / "question.html").write_text(_question_html(config), encoding="utf-8")
    if config["kind"] == "image":  # students download the scene from the question's page
        files = output / "clientFilesQuestion"
        shutil.copytree(kit / Path(config["scene"]).parent, files)
    (output / "README.md").write_text(_prairielearn_readme(config, docker_image, image_dir.name), encoding="utf-8")
    return image_dir


def _image_folder(question):
    """Where the grading image's Dockerfile and wheel go: beside the question, not in it."""
    return question.with_name(question.name + "-grader-image")


def _question_html(config):
    if config["kind"] == "image":
        scene = Path(config["scene"]).name
        upload = f"{config['image']}.exr"
        ask = (f"<p>Render the scene <a href=\"{{{{options.client_files_question_url}}}}/{scene}\"><code>{scene}</code></a> "
               f"({config['width']}×{config['height']}, as your renderer's {config['method']} method) and hand in "
               f"<code>{upload}</code>: linear radiance, float32 RGB.</p>")
        hint = (f"<!-- gi-oracle accepts {config['image']}.png, .pfm, .ppm … as well: list the one name students "
                "upload in file-names. -->")
    else:
        upload = config["module"] or "raytracer.py"
        ask = (f"<p>Hand in <code>{upload}</code>, a Python module defining "
               + ", ".join(f"<code>{f}</code>" for f in config["functions"]) + " (see the course's contract).</p>")
        hint = ""
    return ("<pl-question-panel>\n" + ask + "\n</pl-question-panel>\n\n" + (hint + "\n" if hint else "")
            + f"<pl-file-upload file-names=\"{upload}\"></pl-file-upload>\n\n"
            "<pl-submission-panel>\n  <pl-external-grader-results></pl-external-grader-results>\n"
            "  <pl-file-preview></pl-file-preview>\n</pl-submission-panel>\n")


def _what(config):
    if config["kind"] == "image":
        return (f"Students hand in `{config['image']}.exr` (or `.png`, `.pfm`, … with the same stem), a "
                f"{config['width']}×{config['height']} render of `{config['scene']}`; it is graded by `gi-oracle grade` "
                f"against the {config['method']} reference baked into `cache/` ({' '.join(config['grade_args'])}).")
    module = f"`{config['module']}`" if config["module"] else "one Python module (any name)"
    return (f"Students hand in {module} defining {', '.join(config['functions'])}; it is checked by "
            f"`gi-oracle check {' '.join(config['check_args'])}` (each function's laws by property tests).")


_SCORES = """Every submission gets a result with a score and a reason: a missing file names the file expected,
an unreadable or wrong-size image says so, a crash or a time-out ({limit:g} s) scores 0 with the
reason. A full score is {points:g} points: set the assignment's total to {points:g}.
"""


def _gradescope_readme(config):
    return f"""# gi-oracle autograder for Gradescope (gi-oracle {config['gi_oracle']})

{_what(config)}

Upload this zip as the assignment's autograder ("Zip file upload"). Gradescope runs `setup.sh` once
(it installs Python if the image has none, and gi-oracle from `{config['wheel']}` with its
dependencies from PyPI), then `run_autograder` for each submission.

{_SCORES.format(limit=config['time_limit'], points=config['points'])}
## Try it before uploading

`run_autograder` honours `AUTOGRADER_ROOT` (default `/autograder`): unzip the kit into
`DIR/source`, put a submission in `DIR/submission`, and run it; the result is
`DIR/results/results.json`. gi-oracle there is `$GI_ORACLE` when set, else the one `setup.sh`
installed, else `gi-oracle` on your PATH:

```bash
mkdir -p trial/submission && unzip autograder.zip -d trial/source
cp my_render.exr trial/submission/{config.get('image', 'render')}.exr   # or a student's module
AUTOGRADER_ROOT=trial bash trial/source/run_autograder && cat trial/results/results.json
```
"""


def _prairielearn_readme(config, docker_image, image_dir):
    return f"""# gi-oracle question for PrairieLearn (gi-oracle {config['gi_oracle']})

{_what(config)}

1. Build and push the grading image (PrairieLearn grades without network, so gi-oracle is in it):
   `cd ../{image_dir} && docker build --platform linux/amd64 -t {docker_image} . && docker push {docker_image}`
   (name it under your Docker Hub account, then change `externalGradingOptions.image` in `info.json`).
2. Put this folder under your course's `questions/` and sync. `tests/` is the grader
   (`/grade/tests/run_grader`, the entrypoint); students' files arrive in `/grade/student`.

{_SCORES.format(limit=config['time_limit'], points=config['points'])}
## Try it before syncing

`run_grader` honours `GRADE_ROOT` (default `/grade`); gi-oracle there is `$GI_ORACLE`, else
`gi-oracle` on your PATH:

```bash
mkdir -p trial/student && cp -r tests trial/tests && cp my_render.exr trial/student/
GRADE_ROOT=trial bash trial/tests/run_grader && cat trial/results/results.json
```
"""
