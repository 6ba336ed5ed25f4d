"""``dataset_check``: validate dataset folders, report bad rows with their line numbers, repair with ``--repair``.

Run it as ``rosrun usv_docking dataset_check DIR... [--repair] [--fast] [--quiet]``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from typing import List, Optional, Sequence

from usv_docking.dataset.reader import Scene, find_scenes, load_scene
from usv_docking.dataset.schema import IMAGE_RE, IMAGES_DIR, DatasetError
from usv_docking.dataset.writer import repair_scene

__all__ = ["main"]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``dataset_check``: validate (and with ``--repair`` repair) dataset folders.

    Prints one line per issue (``file:line: message``) and a summary per
    scene. Every image is decoded and checked against meta.yaml's size unless
    ``--fast`` (then only its header and length are). Exit status 0 when no
    issues remain, 1 when some do, 2 when a scene cannot be read at all.
    """
    parser = argparse.ArgumentParser(
        prog="dataset_check",
        description="Validate docking dataset folders: report bad rows with their line numbers; optionally repair.",
    )
    parser.add_argument("paths", nargs="+", help="dataset folders (of scene folders) or scene folders")
    parser.add_argument(
        "--repair",
        action="store_true",
        help="repair in place: drop bad rows, quarantine orphan images and those of rows with a bad image",
    )
    parser.add_argument(
        "--fast",
        action="store_true",
        help="check each image's header and length only, do not decode it (decoding takes ~10 ms per image)",
    )
    parser.add_argument("--decode", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for scripts
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    args = parser.parse_args(argv)
    verify = not args.fast
    progress = verify and sys.stderr.isatty()

    status = 0
    total_rows = 0
    total_issues = 0
    for root in args.paths:
        try:
            scene_dirs = find_scenes(root)
        except DatasetError as e:
            print("error: %s" % e, file=sys.stderr)
            status = 2
            continue
        if not scene_dirs:
            print("error: %s: no scene folders found" % root, file=sys.stderr)
            status = 2
        for scene_dir in scene_dirs:
            try:
                if args.repair:
                    report = repair_scene(scene_dir, verify_images=verify)
                    print(str(report))
                # After a repair every kept image was just decoded: the header check suffices.
                scene = load_scene(
                    scene_dir, check_images=True, verify_images=verify and not args.repair, progress=progress
                )
            except DatasetError as e:
                print("error: %s" % e, file=sys.stderr)
                status = 2
                continue
            if not args.quiet:
                for issue in scene.issues:
                    print(str(issue))
            # Images without a row are not an error of the table, but worth telling.
            orphans = _orphan_images(scene)
            if orphans and not args.quiet:
                for name in orphans:
                    print(
                        "%s: image without a row (dataset_check --repair moves it aside)"
                        % os.path.join(scene_dir, IMAGES_DIR, name)
                    )
            n_issues = len(scene.issues) + len(orphans)
            total_rows += len(scene)
            total_issues += n_issues
            print("%s: %d rows, %d issues" % (scene_dir, len(scene), n_issues))
            if n_issues and status == 0:
                status = 1
    print("total: %d rows, %d issues" % (total_rows, total_issues))
    return status


def _orphan_images(scene: Scene) -> List[str]:
    images_dir = os.path.join(scene.path, IMAGES_DIR)
    if not os.path.isdir(images_dir):
        return []
    referenced = {os.path.normpath(r.image) for r in scene.records}
    # Rows that were reported bad still name their image: not an orphan of the table.
    for i in scene.issues:
        m = re.match(r"^[^,]*,([^,]*)", i.raw)
        if m:
            referenced.add(os.path.normpath(m.group(1).strip()))
    # Regular files only: what a repair moves aside (a folder of that name is not an image).
    return [
        n
        for n in sorted(os.listdir(images_dir))
        if IMAGE_RE.match(n) and os.path.normpath(os.path.join(IMAGES_DIR, n)) not in referenced
        and os.path.isfile(os.path.join(images_dir, n))
    ]
