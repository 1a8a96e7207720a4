"""Stage ``road@<variant>``: metric scale from the road and the known camera height; road surface.

Reads the final model ``models/refined/<variant>``, the segment stage's per-frame
Cityscapes trainIds ``data/masks/labels``, the images and the sequence's camera (its focal
length is the one the heights are measured at, ``road.focal``). Writes ``road/<variant>/``:
``summary.json`` (scale, or null and the reason; its spread; counts; the orthophoto's
georeference), ``frames.csv`` (each frame's camera height above its road plane, or
why it has none), and with a scale ``orthophoto.png`` (top view of the road, metres,
0 = not seen) and ``surface.ply`` (the same cells as points, model frame in metres), and
``trajectory.txt``: the camera path corrected for scale drift with the camera-height prior
(``road.drift``; poses.txt format, metres, model frame; the path at the global road scale when
too few frames have a local height, empty without a road scale or with ``road.drift.enabled``
false; the summary's ``drift`` says which and why).
Params: ``road``, ``dataset.camera_height``.
"""
from drivesfm import artifacts, road
from drivesfm.io import atomic_path, read_image, read_label_image, write_png
from drivesfm.sequence import Sequence, write_poses
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, _ = variant_arg(params, args)
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)  # no ground truth: the scale must not use it
    rec = artifacts.read_model(artifacts.refined_dir(name))
    camera_height = params.dataset.camera_height
    with atomic_path(artifacts.road_dir(name), is_dir=True) as tmp:
        if rec is None:
            result = road.RoadResult.without_model(sequence.names, camera_height)
        else:
            result = road.analyse(rec, lambda n: read_label_image(artifacts.LABELS / n), sequence.names,
                                  camera_height, params.road, image=lambda n: read_image(sequence.image_path(n)),
                                  reference_camera=sequence.camera)
        if result.surface is not None:
            write_png(tmp / artifacts.ORTHOPHOTO, result.surface.image())
            artifacts.write_surface(tmp / artifacts.SURFACE, result.surface.points(), result.surface.intensity)
        artifacts.write_road_frames(tmp / artifacts.ROAD_FRAMES, result.frames_table())
        write_poses(tmp / artifacts.ROAD_TRAJECTORY, result.drift_poses())
        artifacts.write_summary(tmp, result.summary())


if __name__ == "__main__":
    run(main, "road")
