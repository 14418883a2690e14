"""hloc's features.h5 / matches.h5 (affineformer.sfm.hloc_io): the written layout is hloc's, and
reading it back gives the same keypoints, matches and scores."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from affineformer.errors import UserError
from affineformer.sfm.hloc_io import names_to_pair, read_hloc, write_hloc
from affineformer.sfm.merge import MergedMatches


def _merged() -> MergedMatches:
    rng = np.random.default_rng(0)
    kp = {"a.jpg": rng.uniform(0, 640, (50, 2)).astype(np.float32),
          "sub/b.jpg": rng.uniform(0, 640, (40, 2)).astype(np.float32),
          "c.jpg": rng.uniform(0, 640, (30, 2)).astype(np.float32)}
    m_ab = np.stack([rng.permutation(50)[:25], rng.permutation(40)[:25]], 1)
    m_bc = np.stack([rng.permutation(40)[:12], rng.permutation(30)[:12]], 1)
    return MergedMatches(
        kp,
        {("a.jpg", "sub/b.jpg"): m_ab, ("sub/b.jpg", "c.jpg"): m_bc},
        {("a.jpg", "sub/b.jpg"): rng.uniform(0, 1, 25).astype(np.float32),
         ("sub/b.jpg", "c.jpg"): rng.uniform(0, 1, 12).astype(np.float32)},
    )


def test_round_trip_and_layout(tmp_path):
    merged = _merged()
    feats, matches = write_hloc(merged, tmp_path, {"a.jpg": (640, 480)})
    with h5py.File(feats, "r") as f, h5py.File(matches, "r") as g:
        assert f["sub"]["b.jpg"]["keypoints"].shape == (40, 2)  # a "/" in a name nests groups, as in hloc
        assert list(f["a.jpg"]["image_size"][()]) == [640, 480]
        pair = g[names_to_pair("a.jpg", "sub/b.jpg")]
        assert names_to_pair("a.jpg", "sub/b.jpg") == "a.jpg/sub-b.jpg"
        m0 = pair["matches0"][()]
        assert m0.dtype == np.int32 and m0.shape == (50,) and (m0 >= 0).sum() == 25
        m = merged.matches[("a.jpg", "sub/b.jpg")]
        assert (m0[m[:, 0]] == m[:, 1]).all()
    back = read_hloc(feats, matches, [("a.jpg", "sub/b.jpg"), ("c.jpg", "sub/b.jpg")])
    for name in ("a.jpg", "sub/b.jpg", "c.jpg"):
        np.testing.assert_array_equal(back.keypoints[name], merged.keypoints[name])
    ab = ("a.jpg", "sub/b.jpg")
    order = np.argsort(merged.matches[ab][:, 0])
    np.testing.assert_array_equal(back.matches[ab], merged.matches[ab][order])
    np.testing.assert_array_equal(back.scores[ab], merged.scores[ab][order])
    # a pair asked the other way round comes back with its columns swapped
    bc = merged.matches[("sub/b.jpg", "c.jpg")]
    got = back.matches[("c.jpg", "sub/b.jpg")]
    assert {tuple(r) for r in got} == {(int(c), int(b)) for b, c in bc}


def test_errors(tmp_path):
    with pytest.raises(UserError, match="does not exist"):
        write_hloc(_merged(), tmp_path / "missing")
    feats, matches = write_hloc(_merged(), tmp_path)
    with pytest.raises(UserError, match="no matches for the pair"):
        read_hloc(feats, matches, [("a.jpg", "c.jpg")])
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(UserError, match="not a readable hloc HDF5 file"):
        read_hloc(bad, matches, [("a.jpg", "sub/b.jpg")])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5", "features.h5", "matches.h5"]
