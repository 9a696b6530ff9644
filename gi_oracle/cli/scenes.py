"""gi-oracle scenes: the bundled scenes, one line each."""


def add_arguments(p):
    p.add_argument("--paths", action="store_true", help="also print each scene file's path")


def run(args):
    from gi_oracle.scenes import bundled_scenes, resolve_scene_path

    scenes = bundled_scenes()
    width = max(len(n) for n in scenes)
    for name, description in scenes.items():
        print(f"{name:<{width}}  {description}")
        if args.paths:
            print(f"{'':<{width}}  {resolve_scene_path(name)}")
    return 0
