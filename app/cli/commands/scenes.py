"""``python -m app scenes list|inspect|add|remove|rename|hide|show``: the station's scene list
from the command line (the operator screen's Scenes tab does the same)."""

from __future__ import annotations

import math
import sys

HELP = "the scene list: list, inspect a file, import (add), remove, rename, hide or show a scene"


def add_arguments(parser) -> None:
    parser.add_argument("--library", help="the scene folder (default: the data partition's scenes/)")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    listing = actions.add_parser("list", help="every scene with its state")
    listing.add_argument("--visitor", action="store_true", help="only what visitors see (hidden ones left out)")
    inspect = actions.add_parser("inspect", help="check a .glb/.gltf file without importing it")
    inspect.add_argument("path")
    inspect.add_argument("--thumbnail", help="write the product's thumbnail of it here (.png)")
    add = actions.add_parser("add", help="import a .glb/.gltf file (from a USB stick) into the list")
    add.add_argument("path")
    add.add_argument("--name", help="the scene's short name (default: from the file name)")
    add.add_argument("--display-name", help="what visitors see (default: the file's own name)")
    remove = actions.add_parser("remove", help="delete an imported scene")
    remove.add_argument("name")
    rename = actions.add_parser("rename", help="change the name visitors see")
    rename.add_argument("name")
    rename.add_argument("display_name")
    for verb in ("hide", "show"):
        p = actions.add_parser(verb, help=f"{verb} a scene {'from' if verb == 'hide' else 'to'} visitors")
        p.add_argument("name")


def _describe(entry) -> str:
    kind = "bundled" if entry.bundled else "imported"
    state = "hidden" if entry.hidden else "visible"
    info = entry.info
    extra = ""
    if info:
        far = info.get("far_m")
        far_text = "infinity" if far is None else f"{far:.1f} m"
        extra = (f"  depth {info.get('near_m', math.nan):.2f} m to {far_text}, focus {info.get('focus_m', math.nan):.2f} m, "
                 f"{info.get('triangles', 0)} triangles")
    return f"{entry.name:<24} {state:<8} {kind:<9} {entry.display_name or entry.name}{extra}"


def run(args) -> int:
    from app.scenes.library import SceneLibrary

    if args.action == "inspect":
        from app.io.atomic import write_bytes_atomic
        from app.scenes.inspect import inspect_scene

        report = inspect_scene(args.path)
        print(f"{report.path.name}: {report.summary()}")
        if report.ok and args.thumbnail:
            write_bytes_atomic(args.thumbnail, report.thumbnail_png)
        return 0 if report.ok else 1
    library = SceneLibrary(args.library)
    if args.action == "list":
        for entry in library.entries(include_hidden=not args.visitor):
            print(_describe(entry))
        return 0
    if args.action == "add":
        entry = library.add(args.path, name=args.name, display_name=args.display_name,
                            progress=lambda message: print(message, file=sys.stderr))
        print(_describe(entry))
        return 0
    if args.action == "remove":
        library.remove(args.name)
        print(f"removed {args.name}")
        return 0
    if args.action == "rename":
        print(_describe(library.rename(args.name, args.display_name)))
        return 0
    print(_describe(library.set_hidden(args.name, args.action == "hide")))
    return 0
