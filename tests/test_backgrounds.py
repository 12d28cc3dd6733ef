"""A user's background folder (PASCAL VOC, COCO, ...): every image format read as RGB, a bad or tiny file
skipped with its name, the photos decoded once into an archive that every worker memory-maps."""

from __future__ import annotations

import logging

import imageio.v3 as iio
import numpy as np
import pytest
from PIL import Image

from datamodules.backgrounds import ARCHIVE_SHORT_SIDE, BackgroundSource, PhotoArchive, read_photo


def test_every_format_is_read_as_rgb(tmp_path):
    Image.new("CMYK", (6, 4), (0, 216, 216, 55)).save(tmp_path / "cmyk.jpg", quality=100)
    r, g, b = read_photo(tmp_path / "cmyk.jpg")[2, 3].astype(int)  # C=0, M=Y=85 %, K=22 %: a red, not cyan
    assert r > 150 and g < 80 and b < 80
    Image.new("LA", (5, 3), (90, 128)).save(tmp_path / "grey_alpha.png")
    assert read_photo(tmp_path / "grey_alpha.png").tolist() == np.full((3, 5, 3), 90).tolist()
    iio.imwrite(tmp_path / "dark16.png", np.full((4, 6), 1000, np.uint16))  # 16-bit: 1000 / 257 = 3.9 → 4
    assert read_photo(tmp_path / "dark16.png").shape == (4, 6, 3) and set(np.unique(read_photo(tmp_path / "dark16.png"))) == {4}
    im = Image.new("RGB", (6, 4), (10, 20, 30))
    exif = im.getexif()
    exif[0x0112] = 6  # orientation: rotate 90° clockwise to display
    im.save(tmp_path / "rotated.jpg", exif=exif)
    assert read_photo(tmp_path / "rotated.jpg").shape == (6, 4, 3)
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(ValueError, match=r"bad\.jpg: cannot read this image"):
        read_photo(tmp_path / "bad.jpg")


def _photo(path, h, w, value):
    iio.imwrite(path, np.full((h, w, 3), value, np.uint8))


def test_an_archive_skips_bad_files_by_name_and_is_built_once(tmp_path, caplog):
    folder, cache = tmp_path / "voc", tmp_path / "cache"
    (folder / "sub").mkdir(parents=True)
    _photo(folder / "a.png", 40, 60, 10)
    _photo(folder / "sub" / "b.jpg", 2 * ARCHIVE_SHORT_SIDE, 3 * ARCHIVE_SHORT_SIDE, 200)  # downscaled once
    _photo(folder / "tiny.png", 1, 1, 5)
    full = np.full((30, 30, 3), 50, np.uint8)
    iio.imwrite(folder / "truncated.png", full)
    (folder / "truncated.png").write_bytes((folder / "truncated.png").read_bytes()[:40])
    (folder / "notes.txt").write_text("not an image")
    with caplog.at_level(logging.WARNING):
        archive = PhotoArchive.build(folder, cache=cache)
    assert archive.index["files"] == ["a.png", "sub/b.jpg"] and len(archive) == 2
    assert [s[0] for s in archive.skipped] == ["tiny.png", "truncated.png"]
    assert "tiny.png skipped: 1x1 is smaller than 16 px" in caplog.text and "truncated.png skipped" in caplog.text
    assert archive[0].shape == (40, 60, 3) and int(archive[0].max()) == 10
    assert archive[1].shape == (ARCHIVE_SHORT_SIDE, 3 * ARCHIVE_SHORT_SIDE // 2, 3)
    assert abs(int(archive[1].mean()) - 200) <= 2 and not archive[0].flags.writeable  # a read-only memory map
    built = sorted(cache.iterdir())
    stamp = [p.stat().st_mtime_ns for p in built]
    again = PhotoArchive.build(folder, cache=cache)  # the same folder: the same files, not rebuilt
    assert again.path == archive.path and [p.stat().st_mtime_ns for p in sorted(cache.iterdir())] == stamp
    _photo(folder / "c.png", 20, 20, 99)  # the folder changed: a new archive
    assert len(PhotoArchive.build(folder, cache=cache)) == 3
    # a limit spreads over the sorted names (a, c, sub/b, tiny, truncated): 3 of 5 are the 1st, 3rd and 5th
    assert PhotoArchive.build(folder, limit=3, cache=cache).index["files"] == ["a.png", "sub/b.jpg"]
    src = BackgroundSource.from_config(folder=str(folder), cache=str(cache))
    crop = src.sample(np.random.default_rng(0), 32)
    assert crop.shape == (32, 32, 3) and crop.dtype == np.uint8
    assert all(not p.flags.owndata for p in src._photos_for(32))  # views of the map: no per-worker copies


def test_a_folder_without_readable_images_fails_in_one_line(tmp_path):
    (tmp_path / "a.jpg").write_bytes(b"broken")
    with pytest.raises(FileNotFoundError, match=r"none of its 1 images is readable \(first: a\.jpg: cannot read"):
        PhotoArchive.build(tmp_path, cache=tmp_path / "cache")
    with pytest.raises(FileNotFoundError, match=r"background folder not found: .*missing \(data\.backgrounds\.folder\)"):
        PhotoArchive.build(tmp_path / "missing", cache=tmp_path / "cache")
    with pytest.raises(ValueError, match=r"backgrounds\.limit must be >= 1"):
        _photo(tmp_path / "b.png", 20, 20, 1)
        PhotoArchive.build(tmp_path, limit=0, cache=tmp_path / "cache")


def test_the_training_key_follows_the_background_folders_files(tmp_path):
    from conftest import compose

    from rbpf.objects import default_object
    from trainers.train import train_key

    folder = tmp_path / "photos"
    folder.mkdir()
    _photo(folder / "a.png", 20, 20, 1)
    cfg = compose("train", ["preset=smoke", f"data.backgrounds.folder={folder}"])
    obj = default_object()
    first = train_key(cfg, obj)
    assert train_key(compose("train", ["preset=smoke", f"data.backgrounds.folder={folder}",
                                       f"data.backgrounds.cache={tmp_path / 'elsewhere'}"]), obj) == first
    _photo(folder / "b.png", 20, 20, 2)  # a photo more: other training data, another key
    assert train_key(cfg, obj) != first
