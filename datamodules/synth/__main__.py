"""``python -m datamodules.synth --out data/synth [--scenes N --views V --size W H --seed S]``."""

from __future__ import annotations

import argparse
import time

from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from .generate import GT_INFO_MODES, SynthParams, generate


def main(argv=None) -> None:
    d = SynthParams()
    p = argparse.ArgumentParser(prog="python -m datamodules.synth", description="Render the built-in synthetic BOP dataset.")
    p.add_argument("--out", required=True, help="dataset root to write (BOP layout)")
    p.add_argument("--scenes", type=int, default=d.scenes, help=f"train_pbr scenes (default {d.scenes})")
    p.add_argument("--test-scenes", type=int, default=d.test_scenes, help=f"test scenes (default {d.test_scenes})")
    p.add_argument("--val-scenes", type=int, default=d.val_scenes, help=f"validation scenes (default {d.val_scenes})")
    p.add_argument("--views", type=int, default=d.views, help=f"camera views per scene (default {d.views})")
    p.add_argument("--clip-views", type=int, default=d.clip_views, help=f"consecutive views per short camera path (default {d.clip_views})")
    p.add_argument("--size", type=int, nargs=2, metavar=("W", "H"), default=(d.width, d.height))
    p.add_argument("--focal", type=float, default=d.focal, help="focal length in pixels")
    p.add_argument("--objects", type=int, default=d.num_objects, help=f"number of objects, 1-6 (default {d.num_objects})")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--version", type=int, default=d.version, choices=(1, 2),
                   help=f"scene seeding: 2 = (seed, split, scene), the test/val scenes independent of --scenes; 1 = (seed, index across the splits) (default {d.version})")
    p.add_argument("--gt-info", default=d.gt_info, choices=GT_INFO_MODES,
                   help=f"scene_gt_info of a truncated object: full = its whole silhouette (BOP's), in_image = its pixels inside the image (default {d.gt_info})")
    a = p.parse_args(argv)
    params = SynthParams(scenes=a.scenes, test_scenes=a.test_scenes, val_scenes=a.val_scenes, views=a.views, clip_views=a.clip_views, width=a.size[0], height=a.size[1], focal=a.focal, num_objects=a.objects, seed=a.seed, version=a.version, gt_info=a.gt_info)
    t0 = time.time()
    with Progress(TextColumn("rendering scenes"), BarColumn(), TextColumn("{task.completed}/{task.total}"), TimeElapsedColumn()) as bar:
        task = bar.add_task("scenes", total=params.scenes + params.test_scenes + params.val_scenes)
        generate(a.out, params, progress=lambda done, total: bar.update(task, completed=done))
    n = (params.scenes + params.test_scenes + params.val_scenes) * params.views
    print(
        f"wrote {n} images ({params.scenes} train_pbr + {params.test_scenes} test + {params.val_scenes} val scenes x {params.views} views) "
        f"to {a.out} in {time.time() - t0:.1f} s"
    )


if __name__ == "__main__":
    main()
