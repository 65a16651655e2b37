import numpy as np
import pytest

from hypliloc.data.projection import bev_projection, spherical_pixels, spherical_projection, to_z_up


def point(az_deg, el_deg, r):
    az, el = np.radians(az_deg), np.radians(el_deg)
    return [r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az), r * np.sin(el)]


def test_spherical_pixel_of_known_directions():
    # FOV +10 .. -30 degrees over 40 rows: one degree per row; 360 columns: one degree per column.
    pts = np.array([point(0.5, 9.5, 10), point(90.5, -0.5, 20), point(270.5, -29.5, 40), point(-0.5, 0.5, 5)])
    row, col, r = spherical_pixels(pts, 40, 360, 10.0, -30.0)
    np.testing.assert_array_equal(row, [0, 10, 39, 9])
    np.testing.assert_array_equal(col, [0, 90, 270, 359])
    np.testing.assert_allclose(r, [10, 20, 40, 5])


def test_spherical_projection_values_nearest_and_empty():
    pts = np.array([point(90.5, -0.5, 20), point(90.5, -0.5, 30), point(180.5, -10.5, 150)])
    image = spherical_projection(pts, 40, 360, fov_up_deg=10, fov_down_deg=-30, max_range=100)
    assert image.shape == (40, 360) and image.dtype == np.float32
    assert image[10, 90] == pytest.approx(0.2)  # the nearer of the two points in that pixel
    assert image[20, 180] == 1.0  # beyond max_range: clipped to 1
    assert np.count_nonzero(image) == 2  # every other pixel empty (0)


def test_spherical_projection_out_of_fov_clipped_to_edge_rows():
    pts = np.array([point(10.5, 25, 10), point(20.5, -60, 10)])
    image = spherical_projection(pts, 40, 360, fov_up_deg=10, fov_down_deg=-30, max_range=100)
    assert image[0, 10] == pytest.approx(0.1) and image[39, 20] == pytest.approx(0.1)


def test_z_down_frame_is_turned_up():
    # In a z-down frame (x forward, y right) a point above and to the right of the sensor: z < 0, y > 0.
    down = np.array([[10.0, 10.0, -2.0]])
    np.testing.assert_array_equal(to_z_up(down, z_up=False), [[10.0, -10.0, 2.0]])
    a = spherical_projection(down, 40, 360, fov_up_deg=10, fov_down_deg=-30, max_range=100, z_up=False)
    b = spherical_projection(to_z_up(down, False), 40, 360, fov_up_deg=10, fov_down_deg=-30, max_range=100)
    np.testing.assert_array_equal(a, b)
    row, col = np.argwhere(a)[0]
    assert col == 315 and row < 10  # right of forward is azimuth -45 = 315 degrees; above the horizon


def test_spherical_fov_validation():
    with pytest.raises(ValueError, match="fov_up > fov_down"):
        spherical_projection(np.ones((1, 3)), 4, 4, fov_up_deg=-30, fov_down_deg=10, max_range=10)


def test_bev_pixel_and_highest_point():
    # 100 x 100 pixels over +-50 m: one metre per pixel; row from y, column from x (eq. 5), sensor at the centre.
    pts = np.array([[10.5, -20.5, 1.0], [10.2, -20.2, 3.0], [-49.5, 49.5, -1.5], [60, 0, 9.0]])
    image = bev_projection(pts, 100, 100, x_max=50, y_max=50)
    assert image[29, 60] == 3.0  # the higher of two points in one pixel
    assert image[99, 0] == -1.5
    assert np.count_nonzero(image) == 2  # the point at x = 60 m lies outside the image
    down = bev_projection(pts * [1, -1, -1], 100, 100, x_max=50, y_max=50, z_up=False)
    np.testing.assert_array_equal(down, image)
