"""The flow model without images: exact projections of known ground points, scipy oracles.

Rays are projected with numpy geometry only, ``p = R(t)^T (X - P(t)) / |X - P(t)|``, with the
attitude from scipy's ``Rotation`` (``R(t) = R0 exp(Omega t)``), then fed to the estimators.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import integrate
from scipy.spatial.transform import Rotation

from flightmath.camera import CameraParams
from groundstation.flow import (FlowPipeline, SphereCamera, cap_estimate, cap_gain,
                                cap_gain_diag, lsq_estimate, spherical_flow, w_from_cap_integral)

E3 = np.array([0.0, 0.0, 1.0])
DT = 0.04


class Scene:
    """A plane (unit normal ``eta``, distance ``d0`` at t=0, moving with ``v_t``) under a
    camera at ``P0`` moving with ``v``, attitude ``R0`` turning at body rate ``omega``."""

    def __init__(self, r0: Rotation, v, omega, d0, v_t=(0, 0, 0), eta=E3):
        self.r0, self.v, self.omega = r0, np.asarray(v, float), np.asarray(omega, float)
        self.d0, self.v_t, self.eta = d0, np.asarray(v_t, float), np.asarray(eta, float)
        self.p0 = np.zeros(3)

    def rot(self, t) -> Rotation:
        return self.r0 * Rotation.from_rotvec(self.omega * t)

    def ground_points(self, rays_b):
        """Plane points seen at t = 0 along body rays (N, 3)."""
        rays_n = self.r0.apply(rays_b)
        s = self.d0 / (rays_n @ self.eta)
        assert np.all(s > 0)
        return self.p0 + s[:, None] * rays_n

    def rays(self, ground, t):
        rel = ground + self.v_t * t - (self.p0 + self.v * t)
        rel /= np.linalg.norm(rel, axis=1, keepdims=True)
        return self.rot(t).inv().apply(rel)

    def true_w(self, t):
        d = self.d0 + self.eta @ (self.v_t - self.v) * t
        return (self.v - self.v_t) / d


def rotation_to(axis) -> Rotation:
    """A rotation taking e3 to ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    if np.allclose(axis, E3):
        return Rotation.identity()
    return Rotation.align_vectors([axis], [E3])[0]


def cone_rays(rng, n, axis, half_angle):
    """``n`` rays uniform in solid angle within ``half_angle`` of ``axis``."""
    z = rng.uniform(np.cos(half_angle), 1.0, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    s = np.sqrt(1 - z * z)
    local = np.column_stack([s * np.cos(phi), s * np.sin(phi), z])
    return rotation_to(axis).apply(local)


def cap_nodes(axis, theta0, n_theta=24, n_phi=48):
    """Product Gauss-Legendre (in cos th) x uniform (in phi) nodes over a cap, with weights."""
    x, wx = np.polynomial.legendre.leggauss(n_theta)
    c = np.cos(theta0) + (x + 1) * (1 - np.cos(theta0)) / 2
    wc = wx * (1 - np.cos(theta0)) / 2
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    cc, pp = np.meshgrid(c, phi, indexing="ij")
    s = np.sqrt(1 - cc ** 2)
    local = np.column_stack([(s * np.cos(pp)).ravel(), (s * np.sin(pp)).ravel(), cc.ravel()])
    wts = (wc[:, None] * np.full(n_phi, 2 * np.pi / n_phi)[None, :]).ravel()
    return rotation_to(axis).apply(local), wts


def random_scene(seed, max_tilt_deg=15.0):
    rng = np.random.default_rng(seed)
    tilt = np.radians(rng.uniform(0, max_tilt_deg))
    axis = rng.normal(size=3)
    axis[2] = 0
    r0 = Rotation.from_rotvec(rng.uniform(-np.pi, np.pi) * E3) * Rotation.from_rotvec(
        tilt * axis / np.linalg.norm(axis))
    omega = rng.normal(size=3)
    omega *= rng.uniform(0, 1.0) / np.linalg.norm(omega)
    return rng, Scene(r0, rng.uniform(-1, 1, 3) * [1, 1, 0.5], omega, rng.uniform(0.5, 3.0),
                      v_t=rng.uniform(-0.5, 0.5, 3) * [1, 1, 0.3])


# -- the cap gain -----------------------------------------------------------------------------

@pytest.mark.parametrize("theta0_deg", [5.0, 20.0, 45.0, 80.0])
def test_cap_gain_matches_numerical_quadrature(theta0_deg):
    th0 = np.radians(theta0_deg)

    def integrand(th, ph, i, j):
        p = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        return np.cos(th) * ((i == j) - p[i] * p[j]) * np.sin(th)

    lam = np.array([[integrate.dblquad(integrand, 0, 2 * np.pi, 0, th0, args=(i, j),
                                       epsabs=1e-12)[0] for j in range(3)] for i in range(3)])
    assert np.allclose(lam, np.diag(cap_gain_diag(th0)), atol=1e-10)
    assert np.allclose(cap_gain(th0), lam, atol=1e-10)
    mean_p = integrate.dblquad(lambda th, ph: np.cos(th) * np.sin(th), 0, 2 * np.pi, 0, th0)[0]
    assert mean_p == pytest.approx(np.pi * np.sin(th0) ** 2, rel=1e-10)


def test_cap_gain_for_a_tilted_platform_is_the_rotated_diagonal():
    eta = np.array([0.2, -0.1, 1.0])
    eta /= np.linalg.norm(eta)
    r_t = Rotation.align_vectors([eta], [E3])[0].as_matrix()
    th0 = np.radians(25)
    assert np.allclose(cap_gain(th0, eta), r_t @ np.diag(cap_gain_diag(th0)) @ r_t.T)


@pytest.mark.parametrize("seed", range(4))
def test_cap_formula_recovers_w_with_the_rotation_term(seed):
    """(2.40)-(2.41) with Omega: the instantaneous flow (central difference of the exact
    projection) integrated over the cap by quadrature gives back w."""
    _, sc = random_scene(seed, max_tilt_deg=30)
    th0 = np.radians(35)
    nodes, wts = cap_nodes(sc.r0.inv().apply(E3), th0)
    ground = sc.ground_points(nodes)
    h = 1e-6
    p_dot = (sc.rays(ground, h) - sc.rays(ground, -h)) / (2 * h)
    phi = wts @ p_dot
    w = w_from_cap_integral(phi, sc.r0.as_matrix(), th0, omega_b=sc.omega)
    assert np.allclose(w, sc.true_w(0.0), atol=1e-7)


def _two_view_cap_flow(seed, dt, th0=np.radians(20)):
    _, sc = random_scene(seed)
    nodes, wts = cap_nodes(sc.r0.inv().apply(E3), th0)
    ground = sc.ground_points(nodes)
    d_r = (sc.rot(0).inv() * sc.rot(dt)).as_matrix()
    p_mid, p_dot = spherical_flow(sc.rays(ground, 0), sc.rays(ground, dt), d_r, dt)
    return sc, nodes, wts, p_mid, p_dot


@pytest.mark.parametrize("seed", range(4))
def test_cap_estimate_recovers_w_from_two_close_derotated_views(seed):
    th0 = np.radians(20)
    sc, nodes, wts, p_mid, p_dot = _two_view_cap_flow(seed, 1e-4, th0)
    sol = cap_estimate(p_mid, p_dot, wts, sc.r0.as_matrix(), th0 * 1.0001, p_nodes=nodes)
    truth = sc.true_w(0.5e-4)
    assert np.allclose(sol.w_ned, truth, atol=1e-3 * np.linalg.norm(truth) + 1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_at_25_hz_the_cap_is_biased_in_z_and_the_least_squares_is_not(seed):
    """The cap integral assumes the flow is sampled on fixed nodes; two-view flow is sampled on
    points that moved by ``p_dot dt/2``, an error ``O(dt |w|^2)`` in ``phi`` that the small z
    gain ``sin^2 th0 / 2`` amplifies.  The point-wise least squares on the same samples has no
    such term (each residual is evaluated where its sample is)."""
    th0 = np.radians(20)
    sc, nodes, wts, p_mid, p_dot = _two_view_cap_flow(seed, DT, th0)
    truth = sc.true_w(DT / 2)
    cap = cap_estimate(p_mid, p_dot, wts, sc.r0.as_matrix(), th0 * 1.0001, p_nodes=nodes)
    lsq = lsq_estimate(p_mid, p_dot, sc.r0.as_matrix(), scale=1e-3, inlier_threshold=1.0)
    norm = np.linalg.norm(truth)
    assert np.allclose(cap.w_ned[:2], truth[:2], atol=0.01 * norm)
    assert np.allclose(lsq.w_ned, truth, atol=1e-3 * norm + 1e-6)
    assert abs(lsq.w_ned[2] - truth[2]) < 0.1 * abs(cap.w_ned[2] - truth[2])


# -- the robust least squares -----------------------------------------------------------------

@pytest.mark.parametrize("seed", range(8))
def test_lsq_recovers_w_from_two_exact_views(seed):
    rng, sc = random_scene(seed)
    rays0 = cone_rays(rng, 208, E3, np.radians(25))
    ground = sc.ground_points(rays0)
    d_r = (sc.rot(0).inv() * sc.rot(DT)).as_matrix()
    p_mid, p_dot = spherical_flow(sc.rays(ground, 0), sc.rays(ground, DT), d_r, DT)
    sol = lsq_estimate(p_mid, p_dot, sc.r0.as_matrix(), scale=1e-3, inlier_threshold=1.0)
    truth = sc.true_w(DT / 2)
    assert np.allclose(sol.w_ned, truth, atol=1e-3 * np.linalg.norm(truth) + 1e-6)
    assert sol.inliers.all()


def test_lsq_recovers_w_for_a_tilted_platform():
    rng = np.random.default_rng(3)
    eta = np.array([0.15, 0.1, 1.0])
    eta /= np.linalg.norm(eta)
    sc = Scene(Rotation.from_euler("ZYX", [0.4, 0.1, -0.05]), (0.3, -0.2, 0.2),
               (0.2, 0.3, -0.1), 1.3, v_t=(0.1, 0.0, -0.1), eta=eta)
    ground = sc.ground_points(cone_rays(rng, 208, E3, np.radians(25)))
    d_r = (sc.rot(0).inv() * sc.rot(DT)).as_matrix()
    p_mid, p_dot = spherical_flow(sc.rays(ground, 0), sc.rays(ground, DT), d_r, DT)
    sol = lsq_estimate(p_mid, p_dot, sc.r0.as_matrix(), scale=1e-3, inlier_threshold=1.0,
                       eta_ned=eta)
    truth = sc.true_w(DT / 2)
    assert np.allclose(sol.w_ned, truth, atol=1e-3 * np.linalg.norm(truth) + 1e-6)


@pytest.mark.parametrize("seed", range(4))
def test_lsq_ignores_a_quarter_of_gross_mismatches(seed):
    rng, sc = random_scene(seed)
    rays0 = cone_rays(rng, 208, E3, np.radians(25))
    ground = sc.ground_points(rays0)
    p1 = sc.rays(ground, DT)
    bad = rng.random(len(p1)) < 0.25
    p1[bad] = cone_rays(rng, int(bad.sum()), E3, np.radians(25))       # wrong matches
    p1[~bad] += rng.normal(0, 0.1 / 725, (int((~bad).sum()), 3))         # 0.1 px noise
    p1 /= np.linalg.norm(p1, axis=1, keepdims=True)
    d_r = (sc.rot(0).inv() * sc.rot(DT)).as_matrix()
    p_mid, p_dot = spherical_flow(sc.rays(ground, 0), p1, d_r, DT)
    per_px = 1 / (725 * DT)
    sol = lsq_estimate(p_mid, p_dot, sc.r0.as_matrix(), scale=0.3 * per_px,
                       inlier_threshold=1.0 * per_px)
    truth = sc.true_w(DT / 2)
    assert np.allclose(sol.w_ned[:2], truth[:2], atol=0.01 * np.linalg.norm(truth) + 2e-3)
    assert abs(sol.w_ned[2] - truth[2]) < 0.02 * np.linalg.norm(truth) + 5e-3
    assert not sol.inliers[bad].any() or sol.inliers[bad].mean() < 0.05


@pytest.mark.parametrize("v, d, w", [((1.0, 0, 0), 2.0, (0.5, 0, 0)),
                                     ((0, 0, 0.5), 2.0, (0, 0, 0.25)),
                                     ((0, -0.6, 0), 1.5, (0, -0.4, 0))])
def test_sign_and_definition_of_w(v, d, w):
    """North 1 m/s at 2 m over a static floor: w = (0.5, 0, 0); descending 0.5 m/s: w_z = +0.25."""
    pipe = FlowPipeline()
    sc = Scene(Rotation.identity(), v, (0, 0, 0), d)
    ground = sc.ground_points(pipe.grid_rays_b)
    dt = 1e-4      # short interval: truth at the midpoint equals the initial w to 1e-4
    p_mid, p_dot = spherical_flow(sc.rays(ground, 0), sc.rays(ground, dt), np.eye(3), dt)
    sol = lsq_estimate(p_mid, p_dot, np.eye(3), scale=1e-3, inlier_threshold=1.0)
    assert np.allclose(sol.w_ned, w, atol=2e-4)


def test_pure_rotation_derotates_to_zero_flow():
    rng = np.random.default_rng(5)
    sc = Scene(Rotation.from_euler("ZYX", [1.0, 0.2, -0.1]), (0, 0, 0), (0.6, -0.7, 0.4), 1.5)
    ground = sc.ground_points(cone_rays(rng, 208, E3, np.radians(25)))
    d_r = (sc.rot(0).inv() * sc.rot(DT)).as_matrix()
    _, p_dot = spherical_flow(sc.rays(ground, 0), sc.rays(ground, DT), d_r, DT)
    assert np.abs(p_dot).max() < 1e-12


def test_spherical_flow_has_the_arc_speed():
    """A point moving along a great circle at 2 rad/s: the flow is 2 rad/s, not the chord's."""
    dt, rate = 0.04, 2.0
    p0 = np.array([[1.0, 0, 0]])
    p1 = np.array([[np.cos(rate * dt), np.sin(rate * dt), 0]])
    p_mid, p_dot = spherical_flow(p0, p1, np.eye(3), dt)
    assert np.allclose(p_mid, [[np.cos(rate * dt / 2), np.sin(rate * dt / 2), 0]])
    assert np.linalg.norm(p_dot) == pytest.approx(rate, rel=1e-12)
    assert p_dot @ p_mid[0] == pytest.approx(0.0, abs=1e-13)


# -- solid angles and the cap in the field of view --------------------------------------------

def _monte_carlo_image_solid_angle(cam, margin, n=400_000, seed=0):
    """Solid angle of the (inset) image by sampling directions and projecting them forward."""
    rng = np.random.default_rng(seed)
    half = np.radians(45)
    rays = cone_rays(rng, n, E3, half)
    px, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.matrix, cam.dist)
    px = px.reshape(-1, 2)
    inside = ((px[:, 0] >= margin) & (px[:, 0] <= cam.width_px - 1 - margin)
              & (px[:, 1] >= margin) & (px[:, 1] <= cam.height_px - 1 - margin))
    cone = 2 * np.pi * (1 - np.cos(half))
    f = inside.mean()
    return cone * f, cone * np.sqrt(f * (1 - f) / n)


def test_pixel_solid_angles_integrate_to_the_image_solid_angle():
    cam = CameraParams()
    sphere = SphereCamera.from_camera(cam, margin_px=0.0)
    step = 4.0
    u, v = np.meshgrid(np.arange(step / 2, cam.width_px - 1, step),
                       np.arange(step / 2, cam.height_px - 1, step))
    total = sphere.solid_angle_per_px2(np.column_stack([u.ravel(), v.ravel()])).sum() * step ** 2
    truth, sigma = _monte_carlo_image_solid_angle(cam, 0.0)
    assert abs(total - truth) < 4 * sigma + 1e-3 * truth


def test_grid_weights_cover_the_inset_image():
    pipe = FlowPipeline()
    truth, sigma = _monte_carlo_image_solid_angle(pipe.camera, pipe.sphere.margin_px)
    assert pipe.grid_solid_angle.sum() == pytest.approx(truth, rel=0.01)
    # and they are not uniform (pinhole cos^3 fall-off against barrel distortion: ~11 %)
    assert pipe.grid_solid_angle.max() / pipe.grid_solid_angle.min() > 1.08


@pytest.mark.parametrize("euler", [(0, 0, 0), (0.1, 0, 0), (0, -0.12, 0.5), (0.2, 0.1, 0)])
def test_largest_cap_just_fits_in_the_usable_image(euler):
    cam = CameraParams()
    sphere = SphereCamera.from_camera(cam, margin_px=10.0)
    n_b = Rotation.from_euler("xyz", euler).inv().apply(E3)
    th0 = sphere.max_cap_half_angle(n_b)
    assert th0 > 0

    def ring_inside(theta):
        a = np.linspace(0, 2 * np.pi, 720, endpoint=False)
        local = np.column_stack([np.sin(theta) * np.cos(a), np.sin(theta) * np.sin(a),
                                 np.full(a.shape, np.cos(theta))])
        ring = rotation_to(n_b).apply(local)
        px, _ = cv2.projectPoints(ring @ cam.r_body_from_camera, np.zeros(3), np.zeros(3),
                                  cam.matrix, cam.dist)
        px = px.reshape(-1, 2)
        m = 10.0 - 1e-6
        return np.all((px[:, 0] >= m) & (px[:, 0] <= cam.width_px - 1 - m)
                      & (px[:, 1] >= m) & (px[:, 1] <= cam.height_px - 1 - m))

    assert ring_inside(th0 - np.radians(0.2))
    assert not ring_inside(th0 + np.radians(0.5))


def test_cap_outside_the_view_has_no_extent():
    sphere = SphereCamera.from_camera(CameraParams())
    n_b = Rotation.from_euler("y", 0.5).inv().apply(E3)     # 29 deg pitch: centre off the image
    assert sphere.max_cap_half_angle(n_b) == 0.0


def test_lsq_takes_the_plane_below_when_the_deck_edge_is_in_view():
    """Two planes in view: the deck (1.0 m below) under the centre of the image,
    the floor (1.3 m below) around it on the outside -- the majority of points.
    The consensus restart finds the deck's flow, the one the sonar also sees."""
    from groundstation.flow.inertial_average import lsq_estimate
    rng = np.random.default_rng(7)
    v = np.array([0.4, -0.2, 0.1])
    # Rays within 25 deg of straight down (body = NED, level).
    theta = np.arccos(rng.uniform(np.cos(np.radians(25)), 1.0, 300))
    phi = rng.uniform(0, 2 * np.pi, 300)
    p = np.column_stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    on_deck = theta < np.radians(13)               # ~27% of the points
    d = np.where(on_deck, 1.0, 1.3)
    cos_t = p[:, 2]
    p_dot = -(cos_t / d)[:, None] * (v - (p @ v)[:, None] * p)   # (2.37), no rotation
    sol = lsq_estimate(p, p_dot, np.eye(3), scale=0.003, inlier_threshold=0.01)
    np.testing.assert_allclose(sol.w_ned, v / 1.0, rtol=0.02)
    assert sol.inliers[on_deck].mean() > 0.95 and sol.inliers[~on_deck].mean() < 0.1
