"""Procedural textures and MuJoCo-rendered egocentric views."""

import numpy as np
import pytest

from woi.data.surfaces import SURFACE_NAMES, get_surface
from woi.data.textures import TextureConfig, make_texture, material_for


def test_textures_deterministic_per_seed_and_varied_across_seeds():
    cfg = TextureConfig(size=64)
    for s in SURFACE_NAMES:
        a, b, c = make_texture(s, 1, cfg), make_texture(s, 1, cfg), make_texture(s, 2, cfg)
        assert a.shape == (64, 64, 3) and a.dtype == np.uint8
        assert np.array_equal(a, b)
        assert np.abs(a.astype(int) - c.astype(int)).mean() > 3
    # surfaces differ on average colour (snow is bright, marsh is dark)
    assert make_texture("snowy", 0, cfg).mean() > 2 * make_texture("marshy", 0, cfg).mean()
    assert material_for("icy", 0).reflectance > material_for("grassy", 0).reflectance


def test_rendered_views_are_labeled_and_vary(tmp_path):
    from woi.data.images import load_image
    from woi.data.manifest import read_manifest
    from woi.data.synthetic import SynthConfig, TerrainRenderer, generate

    cfg = SynthConfig(per_surface=3, views_per_scene=3, image_size=32, texture_size=64)
    m = generate(tmp_path, cfg, split=None, progress=False)
    own = generate(tmp_path / "own", SynthConfig(per_surface=1, image_size=32, texture_size=64, scene="own"),
                   split=None, progress=False)
    assert len(own) == 10
    assert len(m) == 30
    back = read_manifest(tmp_path / "manifest.jsonl")
    for r in back.rows:
        assert r.mu == get_surface(r.surface).mu
        assert 30 <= r.meta["pitch_deg"] <= 60 and 0.5 <= r.meta["lookahead"] <= 1.5
        assert 1.1 <= r.meta["height"] <= 1.3
    imgs = {r.surface: load_image(back.path_of(r)) for r in back.rows}
    assert imgs["snowy"].mean() > imgs["marshy"].mean() + 40  # textures reached the render
    views = [load_image(back.path_of(r)) for r in back.rows if r.surface == "icy"]
    assert np.abs(views[0].astype(int) - views[1].astype(int)).mean() > 1  # camera pose varies

    tr = TerrainRenderer(cfg)  # the G1 scene through the robot's head_camera
    try:
        for s in ("icy", "sandy"):
            tile, _ = tr.show_surface(s, 3)
            # every tile now shows the surface and carries its μ (what the physics sees)
            for t in tr.tiles:
                assert tr.model.geom_friction[t.geom_id][0] == pytest.approx(get_surface(s).mu)
                assert tr.model.geom_matid[t.geom_id] == tr.looks.mat_id[s]
            pose = tr.sample_pose(tile, np.random.default_rng(1))
            tr.render(pose)
            gx, gy, h = tr.camera_gaze()
            assert h == pytest.approx(pose.height, abs=1e-6)
            assert (gx, gy) == pytest.approx(pose.gaze(), abs=1e-3)  # head camera really at the pose
        # lighting changes the image of the same view
        pose = tr.sample_pose(tile, np.random.default_rng(0))
        tr.set_lighting(0)
        a = tr.render(pose)
        tr.set_lighting(1)
        b = tr.render(pose)
        assert np.abs(a.astype(int) - b.astype(int)).mean() > 1
    finally:
        tr.close()


def test_render_failure_names_the_missing_package(monkeypatch):
    import mujoco

    from woi.sim import render

    def broken(*a, **k):
        raise RuntimeError("Cannot initialize a EGL device display")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1 1 .1' type='plane'/></worldbody></mujoco>")
    with pytest.raises(render.RenderError, match="apt-get install") as info:
        render.Renderer(model, 32, 32)
    assert render.gl_backend() in str(info.value)
    with pytest.raises(render.RenderError, match="offscreen buffer"):
        render.Renderer(model, 4000, 32)


def test_rendering_works_when_mujoco_was_imported_first_without_mujoco_gl():
    """`woi` imports other subcommand modules (which import mujoco) before this one."""
    import os
    import subprocess
    import sys

    gl_vars = ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")
    env = {k: v for k, v in os.environ.items() if k not in gl_vars}
    code = (
        "import mujoco\n"
        "from woi.sim.render import Renderer, gl_backend\n"
        "m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos=\"0 0 3\"/>"
        "<geom size=\"1 1 .1\" type=\"plane\" rgba=\"1 0 0 1\"/></worldbody></mujoco>')\n"
        "d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
        "r = Renderer(m, 16, 16); img = r.render(d); r.close()\n"
        "print(gl_backend(), int(img[..., 0].mean() > img[..., 2].mean()))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    backend, red = out.stdout.split()[-2:]
    assert backend in ("egl", "osmesa") and red == "1"
