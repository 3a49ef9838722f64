"""Sky cube map: face selection, bilinear lookup, gradients, composite."""
import torch

from gsmap.scene.sky import SkyNode, direction_to_face_uv, pixel_directions, sample_cubemap


def test_axis_directions_hit_face_centres():
    d = torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]])
    face, u, v = direction_to_face_uv(d)
    assert face.tolist() == [0, 1, 2, 3, 4, 5]
    torch.testing.assert_close(u, torch.full((6,), 0.5))
    torch.testing.assert_close(v, torch.full((6,), 0.5))


def test_opengl_orientation_of_the_plus_z_face():
    # +z face: u follows +x, v follows -y (rows go down as y decreases in GL).
    _, u, v = direction_to_face_uv(torch.tensor([[0.5, 0.0, 1.0], [0.0, 0.5, 1.0]]))
    assert u[0] > 0.5 and abs(float(v[0]) - 0.5) < 1e-6
    assert v[1] < 0.5 and abs(float(u[1]) - 0.5) < 1e-6


def test_bilinear_lookup_between_texels():
    R = 4
    cm = torch.zeros(6, R, R, 1)
    cm[4, :, :, 0] = torch.arange(R, dtype=torch.float32)[None, :]  # +z face: value = column index
    # u = (x/z + 1)/2; column coordinate u*R - 0.5. Column 1.5 -> u = 0.5 -> x = 0.
    out = sample_cubemap(cm, torch.tensor([[0.0, 0.0, 1.0]]))
    torch.testing.assert_close(out, torch.tensor([[1.5]]))
    # Column 1.25 -> u = 1.75/4 -> x/z = 2u - 1 = -0.125
    out = sample_cubemap(cm, torch.tensor([[-0.125, 0.0, 1.0]]))
    torch.testing.assert_close(out, torch.tensor([[1.25]]))


def test_sky_render_constant_and_differentiable():
    sky = SkyNode.uniform(8, (0.2, 0.4, 0.6))
    K = torch.tensor([[20.0, 0, 15.5], [0, 20.0, 7.5], [0, 0, 1]])
    img = sky.render(K, torch.eye(3), 32, 16)
    assert img.shape == (16, 32, 3)
    torch.testing.assert_close(img, torch.tensor([0.2, 0.4, 0.6]).expand(16, 32, 3))
    img.sum().backward()
    g = sky.cubemap.grad
    assert g[4].abs().sum() > 0           # the camera looks down +z
    assert g[5].abs().sum() == 0          # nothing behind it


def test_pixel_directions_follow_camera_rotation():
    K = torch.tensor([[10.0, 0, 1.0], [0, 10.0, 1.0], [0, 0, 1]])
    R = torch.tensor([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # camera z -> world +x
    d = pixel_directions(K, R, 3, 3).reshape(3, 3, 3)
    torch.testing.assert_close(d[1, 1], torch.tensor([1.0, 0.0, 0.0]))


def test_numba_lookup_equals_torch_formulation_values_and_gradients():
    from gsmap.scene.sky import sample_cubemap_torch

    gen = torch.Generator().manual_seed(0)
    R = 8
    cm = torch.rand(6, R, R, 3, generator=gen)
    d = torch.randn(4000, 3, generator=gen)
    # exact ties between axes and face borders, where the face rule decides
    d[:6] = torch.tensor([[1.0, 1, 0], [1, 0, 1], [0, 1, 1], [-1, -1, -1], [1, 1e-9, -1], [0, 0, 1]])
    a = cm.clone().requires_grad_(True)
    b = cm.clone().requires_grad_(True)
    out_fast, out_ref = sample_cubemap(a, d), sample_cubemap_torch(b, d)
    torch.testing.assert_close(out_fast, out_ref, atol=1e-6, rtol=1e-5)
    w = torch.rand(out_ref.shape, generator=gen)
    (out_fast * w).sum().backward()
    (out_ref * w).sum().backward()
    torch.testing.assert_close(a.grad, b.grad, atol=1e-5, rtol=1e-5)


def test_directions_with_gradient_use_the_differentiable_path():
    cm = torch.rand(6, 4, 4, 3)
    d = torch.tensor([[0.2, -0.1, 1.0]], requires_grad=True)
    sample_cubemap(cm, d).sum().backward()
    assert d.grad is not None and torch.isfinite(d.grad).all()
