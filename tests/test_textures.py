"""bake.textures: loading images and bilinear, wrapped sampling (OpenGL conventions)."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from bake import textures
from bake.colour import srgb_to_linear
from bake.errors import InputError
from bake.material import Texture
from bake.textures import load_texture, sample_texture


def tex(rows, dtype=np.float32):
    """A texture from rows listed top to bottom, as image files store them."""
    a = np.asarray(rows, dtype=dtype)
    if a.ndim == 2:  # a single channel given: make it gray RGB
        a = np.repeat(a[:, :, None], 3, axis=2)
    return Texture(pixels=a)


def s(t, uv, decode=False):
    return sample_texture(t, np.asarray(uv, dtype=np.float64).reshape(-1, 2),
                          decode_srgb=decode)


# ----------------------------------------------------------------------------- sampling


def test_texel_centres_hit_texels_exactly_and_rows_flip():
    # 2x2: top row A B, bottom row C D
    A, B, C, D = (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)
    t = Texture(pixels=np.array([[A, B], [C, D]], dtype=np.float32))
    got = s(t, [[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.75, 0.25]])
    np.testing.assert_array_equal(got, [A, B, C, D])


def test_row_flip_convention_v0_is_bottom_of_image():
    # 1 wide, 2 tall: image row 0 (top) red, row 1 (bottom) blue
    t = Texture(pixels=np.array([[[1, 0, 0]], [[0, 0, 1]]], dtype=np.float32))
    np.testing.assert_array_equal(s(t, [[0.5, 0.25]]), [[0, 0, 1]])   # lower half: bottom row
    np.testing.assert_array_equal(s(t, [[0.5, 0.75]]), [[1, 0, 0]])   # upper half: top row


def test_hand_computed_bilinear():
    # 2x2 gray: top 0, 10 / bottom 20, 30
    t = tex([[0, 10], [20, 30]])
    # centre of the image: the mean of the four texels
    np.testing.assert_allclose(s(t, [[0.5, 0.5]]), [[15, 15, 15]])
    # u = 0.375: x = 0.25 between columns 0 and 1; v = 0.25: bottom row exactly
    # -> 20 * 0.75 + 30 * 0.25 = 22.5
    np.testing.assert_allclose(s(t, [[0.375, 0.25]]), [[22.5] * 3])
    # u = 0.25 (column 0), v = 0.625: y = (1 - 0.625) * 2 - 0.5 = 0.25 from the top
    # -> 0 * 0.75 + 20 * 0.25 = 5
    np.testing.assert_allclose(s(t, [[0.25, 0.625]]), [[5] * 3])
    # both fractions: u = 0.375 (fx 0.25), v = 0.625 (fy 0.25 from the top row)
    # top: 0*.75 + 10*.25 = 2.5; bottom: 20*.75 + 30*.25 = 22.5; 2.5*.75 + 22.5*.25 = 7.5
    np.testing.assert_allclose(s(t, [[0.375, 0.625]]), [[7.5] * 3])


def test_wraps_at_u_one_and_negative_u():
    t = tex([[0, 10, 20, 30]])  # 1 row, 4 columns
    # u = 0: x = -0.5, half way between the last and the first column
    np.testing.assert_allclose(s(t, [[0.0, 0.5]]), [[15] * 3])
    np.testing.assert_allclose(s(t, [[1.0, 0.5]]), [[15] * 3])
    np.testing.assert_allclose(s(t, [[2.0, 0.5]]), [[15] * 3])
    # u = -0.25 is u = 0.75: x = 2.5 -> (20 + 30) / 2
    np.testing.assert_allclose(s(t, [[-0.25, 0.5]]), [[25] * 3])
    np.testing.assert_allclose(s(t, [[0.75, 0.5]]), [[25] * 3])
    # u = 0.1875: x = 0.25 -> 0.75 * 0 + 0.25 * 10
    np.testing.assert_allclose(s(t, [[0.1875, 0.5]]), [[2.5] * 3])
    np.testing.assert_allclose(s(t, [[-3.8125, 0.5]]), [[2.5] * 3])


def test_wraps_in_v_too():
    t = tex([[0], [10], [20], [30]])  # 4 rows top to bottom, 1 column
    # v = 0: between the bottom row (30) and, wrapping, the top row (0)
    np.testing.assert_allclose(s(t, [[0.5, 0.0]]), [[15] * 3])
    np.testing.assert_allclose(s(t, [[0.5, 1.0]]), [[15] * 3])
    np.testing.assert_allclose(s(t, [[0.5, -1.0]]), [[15] * 3])
    # v = 0.125: centre of the bottom row
    np.testing.assert_allclose(s(t, [[0.5, 0.125]]), [[30] * 3])
    np.testing.assert_allclose(s(t, [[0.5, 5.125]]), [[30] * 3])


def test_huge_coordinates_stay_finite():
    t = tex([[0, 10, 20, 30]])
    out = s(t, [[1e15 + 0.125, 0.5], [-1e300, 3e200]])
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[0], [0] * 3, atol=1e-6)


def test_integer_textures_scale_to_unit_range():
    t8 = Texture(pixels=np.array([[[0, 51, 255]]], dtype=np.uint8))
    np.testing.assert_allclose(s(t8, [[0.5, 0.5]]), [[0, 0.2, 1]])
    t16 = Texture(pixels=np.array([[[0, 13107, 65535]]], dtype=np.uint16))
    np.testing.assert_allclose(s(t16, [[0.5, 0.5]]), [[0, 0.2, 1]])


def test_srgb_decoded_before_filtering():
    t = Texture(pixels=np.array([[[0, 0, 0], [128, 128, 128]]], dtype=np.uint8))
    mid = [[0.5, 0.5]]  # half way between the two texels
    plain = s(t, mid, decode=False)
    np.testing.assert_allclose(plain, [[64 / 255] * 3])
    decoded = s(t, mid, decode=True)
    want = float(srgb_to_linear(128 / 255)) / 2          # decode, then filter
    np.testing.assert_allclose(decoded, [[want] * 3], rtol=1e-12)
    assert abs(want - float(srgb_to_linear(64 / 255))) > 0.03  # not filter-then-decode
    # at a texel centre the decoded value is exactly the decoded texel
    np.testing.assert_allclose(s(t, [[0.75, 0.5]], decode=True),
                               [[float(srgb_to_linear(128 / 255))] * 3], rtol=1e-12)


def test_float_textures_are_not_decoded():
    t = tex([[0.5]])
    np.testing.assert_allclose(s(t, [[0.3, 0.3]], decode=True), [[0.5] * 3])


def test_alpha_channel_is_ignored():
    t = Texture(pixels=np.array([[[255, 0, 0, 7]]], dtype=np.uint8))
    out = s(t, [[0.1, 0.9]])
    assert out.shape == (1, 3)
    np.testing.assert_allclose(out, [[1, 0, 0]])


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_uv_raises(bad):
    t = tex([[0, 1]])
    with pytest.raises(ValueError):
        s(t, [[0.5, 0.5], [bad, 0.5]])
    with pytest.raises(ValueError):
        s(t, [[0.5, bad]])


def test_bad_uv_shape_raises():
    with pytest.raises(ValueError):
        sample_texture(tex([[0]]), np.zeros((3, 3)), decode_srgb=False)


def test_chunked_matches_unchunked(monkeypatch):
    rng = np.random.default_rng(1)
    t = Texture(pixels=rng.integers(0, 256, (7, 5, 3)).astype(np.uint8))
    uv = rng.uniform(-3, 3, (1000, 2))
    whole = sample_texture(t, uv, decode_srgb=True)
    monkeypatch.setattr(textures, "_CHUNK", 17)
    chunked = sample_texture(t, uv, decode_srgb=True)
    np.testing.assert_array_equal(whole, chunked)
    assert whole.shape == (1000, 3) and whole.dtype == np.float64
    assert whole.min() >= 0 and whole.max() <= 1


def test_empty_uv():
    assert sample_texture(tex([[0]]), np.zeros((0, 2)), decode_srgb=True).shape == (0, 3)


# ----------------------------------------------------------------------------- loading


def test_load_rgb_png_keeps_rows_top_to_bottom(tmp_path):
    a = np.zeros((2, 3, 3), np.uint8)
    a[0, :, 0] = 255  # top row red
    a[1, :, 2] = 255  # bottom row blue
    Image.fromarray(a).save(tmp_path / "t.png")
    t = load_texture(tmp_path / "t.png")
    assert t.pixels.dtype == np.uint8 and t.pixels.shape == (2, 3, 3)
    np.testing.assert_array_equal(t.pixels, a)
    assert t.is_8bit and t.path.endswith("t.png")
    np.testing.assert_allclose(sample_texture(t, [[0.5, 0.75]], decode_srgb=False), [[1, 0, 0]])


def test_load_rgba(tmp_path):
    a = np.arange(2 * 2 * 4, dtype=np.uint8).reshape(2, 2, 4) * 10
    Image.fromarray(a, "RGBA").save(tmp_path / "t.png")
    t = load_texture(tmp_path / "t.png")
    np.testing.assert_array_equal(t.pixels, a)


def test_load_grayscale_expanded(tmp_path):
    g = np.array([[0, 100], [200, 255]], np.uint8)
    Image.fromarray(g, "L").save(tmp_path / "g.png")
    t = load_texture(tmp_path / "g.png")
    assert t.pixels.shape == (2, 2, 3)
    np.testing.assert_array_equal(t.pixels[:, :, 1], g)
    Image.fromarray(np.stack([g, g[::-1]], axis=2), "LA").save(tmp_path / "ga.png")
    t = load_texture(tmp_path / "ga.png")
    assert t.pixels.shape == (2, 2, 4)
    np.testing.assert_array_equal(t.pixels[:, :, 2], g)
    np.testing.assert_array_equal(t.pixels[:, :, 3], g[::-1])


def test_load_16bit_grayscale(tmp_path):
    g = np.array([[0, 1000], [40000, 65535]], np.uint16)
    Image.fromarray(g).save(tmp_path / "g16.png")
    t = load_texture(tmp_path / "g16.png")
    assert t.pixels.dtype == np.uint16 and t.pixels.shape == (2, 2, 3)
    np.testing.assert_array_equal(t.pixels[:, :, 0], g)
    out = sample_texture(t, [[0.75, 0.25]], decode_srgb=False)  # bottom-right texel
    np.testing.assert_allclose(out, [[1.0] * 3])


def test_load_palette(tmp_path):
    img = Image.new("P", (2, 1))
    img.putpalette([255, 0, 0, 0, 255, 0] + [0] * 762)
    img.putdata([0, 1])
    img.save(tmp_path / "p.png")
    t = load_texture(tmp_path / "p.png")
    np.testing.assert_array_equal(t.pixels, [[[255, 0, 0], [0, 255, 0]]])


def test_missing_texture(tmp_path):
    with pytest.raises(InputError) as e:
        load_texture(tmp_path / "nope.png")
    assert "nope.png" in str(e.value) and "not found" in str(e.value)


def test_directory_texture(tmp_path):
    (tmp_path / "d.png").mkdir()
    with pytest.raises(InputError) as e:
        load_texture(tmp_path / "d.png")
    assert "d.png" in str(e.value) and "directory" in str(e.value)


def test_not_an_image(tmp_path):
    (tmp_path / "x.png").write_text("this is not a PNG\n")
    with pytest.raises(InputError) as e:
        load_texture(tmp_path / "x.png")
    assert "x.png" in str(e.value)
    assert "\n" not in str(e.value)


def test_truncated_image(tmp_path):
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64, 3)).astype(np.uint8)) \
        .save(tmp_path / "full.png")
    data = (tmp_path / "full.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        load_texture(tmp_path / "cut.png")
    assert "cut.png" in str(e.value) and "\n" not in str(e.value)
