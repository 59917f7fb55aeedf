import numpy as np
import pytest
import trimesh

from datamodules.render import EGLRenderer, Mesh, NumpyRenderer, full_masks, make_renderer


def _egl_or_skip():
    try:
        return EGLRenderer()
    except Exception as e:  # no EGL on this machine
        pytest.skip(f"no EGL context: {e}")


def scene(seed=0):
    rng = np.random.default_rng(seed)
    from scipy.spatial.transform import Rotation

    a = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    b = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    meshes = [Mesh(m.vertices, m.faces, rng.random((len(m.vertices), 3))) for m in (a, b)]
    poses = [
        (Rotation.random(random_state=seed + 1).as_matrix(), np.array([0.01, 0.0, 0.5])),
        (Rotation.random(random_state=seed + 2).as_matrix(), np.array([-0.03, 0.02, 0.45])),
    ]
    K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
    return meshes, poses, K


def test_numpy_renderer_follows_the_opencv_pixel_convention():
    """A fronto-parallel square at z = 1 whose corners project to (10, 20) .. (30, 40): exactly
    the integer pixels with 10 <= u <= 30, 20 <= v <= 40 are covered, with depth 1."""
    K = np.array([[100.0, 0, 0], [0, 100.0, 0], [0, 0, 1]])
    v = np.array([[0.1, 0.2, 1.0], [0.3, 0.2, 1.0], [0.3, 0.4, 1.0], [0.1, 0.4, 1.0]])
    m = Mesh(v, [[0, 1, 2], [0, 2, 3]], np.ones((4, 3)))
    out = NumpyRenderer().render([m], [(np.eye(3), np.zeros(3))], K, (64, 64))
    vs, us = np.nonzero(out.inst == 0)
    assert (us.min(), us.max(), vs.min(), vs.max()) == (10, 30, 20, 40)
    assert np.allclose(out.depth[out.inst == 0], 1.0) and (out.depth[out.inst < 0] == 0).all()
    assert np.allclose(out.xyz[25, 20], [0.2, 0.25, 1.0], atol=1e-6)


def test_numpy_renderer_depth_and_xyz_are_consistent_with_the_pose():
    meshes, poses, K = scene()
    out = NumpyRenderer().render(meshes, poses, K, (320, 240))
    for i, (R, t) in enumerate(poses):
        vs, us = np.nonzero(out.inst == i)
        assert len(us) > 100
        X = out.xyz[vs, us].astype(np.float64) @ R.T + t  # model -> camera
        assert np.allclose(X[:, 2], out.depth[vs, us], atol=1e-6)
        uv = X[:, :2] / X[:, 2:] * [K[0, 0], K[1, 1]] + K[:2, 2]
        assert np.abs(uv - np.stack((us, vs), -1)).max() < 1e-3  # the point seen at (u, v) projects to (u, v)


def test_egl_and_numpy_renderers_agree():
    egl = _egl_or_skip()
    meshes, poses, K = scene()
    a = egl.render(meshes, poses, K, (320, 240))
    n = NumpyRenderer().render(meshes, poses, K, (320, 240))
    both = (a.inst >= 0) & (n.inst >= 0)
    assert both.sum() > 5000
    assert ((a.inst >= 0) != (n.inst >= 0)).mean() < 0.002  # coverage differs at most on a few edge pixels
    same = both & (a.inst == n.inst)
    assert same.sum() >= 0.99 * both.sum()
    assert np.abs(a.depth[same] - n.depth[same]).max() < 1e-5  # < 0.01 mm
    assert np.abs(a.xyz[same] - n.xyz[same]).max() < 1e-4
    assert np.abs(a.rgb[same] - n.rgb[same]).max() < 1e-3


def test_egl_renderer_alternating_sizes_keeps_one_framebuffer_each_and_renders_the_same():
    """The synth generator alternates the image's size and a canvas 3x as large: each size's
    framebuffer is made once (remade per switch, the old one leaked ~30 MB a time), and a size
    rendered again gives what it gave the first time, the centre of the large canvas the image."""
    egl = _egl_or_skip()
    meshes, poses, K = scene()
    K_big = K.copy()
    K_big[:2, 2] += (320, 240)
    first = egl.render(meshes, poses, K, (320, 240))
    for _ in range(3):
        big = egl.render(meshes, poses, K_big, (960, 720))
        again = egl.render(meshes, poses, K, (320, 240))
    assert len(egl._fbos) == 2
    assert (again.inst == first.inst).all() and np.array_equal(again.depth, first.depth)
    assert (big.inst[240:480, 320:640] == first.inst).all()
    assert (big.inst[:240] < 0).all() and (big.inst[480:] < 0).all()  # the objects lie inside the image


def test_full_masks_are_unoccluded_and_contain_the_visible_ones():
    meshes, poses, K = scene()
    r = NumpyRenderer()
    out = r.render(meshes, poses, K, (320, 240))
    full = full_masks(r, meshes, poses, K, (320, 240))
    assert full.shape == (2, 240, 320)
    for i in range(2):
        assert (full[i] | ~(out.inst == i)).all()  # visible subset of full
    assert (full[0] & full[1]).any()  # they overlap in the image: one occludes the other


def test_bad_render_calls_raise():
    meshes, poses, K = scene()
    with pytest.raises(ValueError, match="2 meshes but 1 poses"):
        NumpyRenderer().render(meshes, poses[:1], K, (32, 32))
    with pytest.raises(ValueError, match="Mesh.faces"):
        Mesh(np.zeros((3, 3)), [[0, 1, 5]], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="backend"):
        make_renderer("vulkan")
