"""Synthetic egocentric terrain images rendered in MuJoCo from the G1's head camera.

The scene is a row of friction tiles along +x (geoms `tile_000`, `tile_001`, ...; each tile's
friction is its surface's μ), textured with a procedural texture of its surface
(woi.data.textures). By default it is the project's own G1 scene (woi.assets.scene, the floor the
policy walks on) seen through the robot's `head_camera`; `scene="own"` is a robot-free fallback
with a free camera at the same height and pitch. Images are grouped into *scenes*: one scene is one
surface with one texture seed and one lighting seed, seen from several camera poses. Scenes are the `source_id` of the
manifest, so a split by source holds out whole texture + lighting seeds, never single frames.

Camera: the G1's head is ~1.2 m high; the camera is pitched down so its gaze meets the ground
0.7–1.5 m ahead (pitch = atan(h / d), which falls in the 30–60° band), with some yaw. The whole
view lies on tiles of the labeled surface (G1 scene: every tile is painted with it; own scene: a
20 m tile per surface), and generation checks that the gaze point is on the floor.

Texture edits do not recompile the model: one texture slot per tile is allocated at build time
and its `tex_data` is rewritten and re-uploaded per scene, which keeps rendering fast.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

# isort: split
from woi.sim.render import Renderer  # sets MUJOCO_GL before mujoco is imported

# isort: split

import mujoco  # noqa: E402

from woi.data.manifest import Manifest, ManifestRow, SplitConfig, split_by_source
from woi.data.surfaces import SURFACE_NAMES, canonical_name, get_surface
from woi.data.textures import TextureConfig, make_texture, material_for


@dataclass(frozen=True)
class SynthConfig:
    image_size: int = 96  # square images, the CNN's input size
    per_surface: int = 200  # images per surface
    views_per_scene: int = 4  # camera poses per (texture seed, lighting seed)
    seed: int = 0
    scene: str = "g1"  # "g1": woi.assets.scene's G1 on friction tiles, head_camera; "own": tiles only
    tile_length: float = 20.0  # m along +x, own scene (one tile per surface, longer than the view)
    g1_tile_length: float = 2.0  # m, tile length of the G1 scene when rendering (see g1_scene_spec)
    tile_width: float = 20.0  # m along y, own scene
    cam_height: tuple[float, float] = (1.15, 1.25)  # m, G1 head height
    lookahead: tuple[float, float] = (0.7, 1.5)  # m from the camera's foot to the gaze point
    pitch_limits_deg: tuple[float, float] = (30.0, 60.0)  # pitch = atan(h/d) is clipped to this
    yaw_deg: float = 25.0  # ± yaw around the walking direction
    fovy_deg: float = 70.0  # the G1 scene's head_camera fovy (own scene uses it too)
    texture_size: int = 256
    texrepeat_per_m: tuple[float, float] = (0.6, 1.4)  # texture copies per metre (scale variation)
    light_elevation_deg: tuple[float, float] = (35.0, 90.0)
    light_diffuse: tuple[float, float] = (0.35, 0.9)
    ambient: tuple[float, float] = (0.1, 0.4)
    colour_temp_jitter: float = 0.12  # ± warm/cool tint of the light
    licence: str = "generated (CC0)"

    def __post_init__(self) -> None:
        if self.image_size < 16:
            raise ValueError(f"image_size={self.image_size} too small (>= 16)")
        if self.per_surface < 1 or self.views_per_scene < 1:
            raise ValueError(
                f"per_surface={self.per_surface} and views_per_scene={self.views_per_scene} must be >= 1"
            )
        if not 0 < self.lookahead[0] <= self.lookahead[1]:
            raise ValueError(f"lookahead={self.lookahead} must be 0 < low <= high")
        if self.scene not in ("g1", "own"):
            raise ValueError(f"scene={self.scene!r} must be 'g1' or 'own'")


# ---- surface looks (usable on any spec with tile geoms, e.g. the sim2sim scene) ----------------


class SurfaceLooks:
    """One texture + material per surface, added to a spec before compiling; after compiling,
    `paint` rewrites a surface's texture for a seed and `assign` puts surfaces on tile geoms.
    The sim2sim / play loop can use this on the G1 scene so its head camera sees textured tiles."""

    def __init__(self, spec: mujoco.MjSpec, texture_size: int = 256, surfaces: tuple[str, ...] = SURFACE_NAMES):
        self.surfaces = tuple(canonical_name(s) for s in surfaces)
        self.texture_size = texture_size
        if not any(t.name == "woi_sky" for t in spec.textures):
            spec.add_texture(
                name="woi_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                rgb1=[0.6, 0.7, 0.85], rgb2=[0.15, 0.2, 0.3], width=64, height=64,
            )
        for name in self.surfaces:
            # A checker of the right size reserves the texture memory; its pixels are replaced later.
            spec.add_texture(
                name=f"surf_tex_{name}", type=mujoco.mjtTexture.mjTEXTURE_2D,
                builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=texture_size, height=texture_size,
                rgb1=[0.5, 0.5, 0.5], rgb2=[0.4, 0.4, 0.4],
            )
            mat = spec.add_material(name=f"surf_mat_{name}", texuniform=True, texrepeat=[1.0, 1.0])
            mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"surf_tex_{name}"
        self.model: mujoco.MjModel | None = None

    def bind(self, model: mujoco.MjModel) -> SurfaceLooks:
        self.model = model
        obj = mujoco.mjtObj
        self.tex_id = {n: mujoco.mj_name2id(model, obj.mjOBJ_TEXTURE, f"surf_tex_{n}") for n in self.surfaces}
        self.mat_id = {n: mujoco.mj_name2id(model, obj.mjOBJ_MATERIAL, f"surf_mat_{n}") for n in self.surfaces}
        return self

    def paint(self, surface: str, tex_seed: int, renderer: Renderer | None = None,
              texrepeat_per_m: tuple[float, float] = (0.6, 1.4), tile_length: float | None = None) -> dict:
        """Procedural texture + material look of `surface` for `tex_seed` (re-uploaded if a renderer
        is given). With `tile_length`, the repeat is rounded to whole copies per tile so the texture
        continues across tile edges. Returns the look parameters for the manifest."""
        m, name = self.model, canonical_name(surface)
        tid, mid = self.tex_id[name], self.mat_id[name]
        img = make_texture(name, tex_seed, TextureConfig(size=self.texture_size))
        adr = m.tex_adr[tid]
        m.tex_data[adr:adr + img.size] = img.reshape(-1)
        if renderer is not None:
            renderer.upload_texture(tid)
        look = material_for(name, tex_seed)
        rep = float(np.random.default_rng([tex_seed, 11]).uniform(*texrepeat_per_m))
        if tile_length:
            rep = max(1, round(rep * tile_length)) / tile_length
        m.mat_texrepeat[mid] = [rep, rep]
        m.mat_specular[mid] = look.specular
        m.mat_shininess[mid] = look.shininess
        m.mat_reflectance[mid] = look.reflectance
        return {"texrepeat": rep, **asdict(look)}

    def assign(self, geom_ids, surfaces) -> None:
        """Put each surface's material and μ on the matching tile geom."""
        for gid, s in zip(geom_ids, surfaces):
            name = canonical_name(s)
            self.model.geom_matid[gid] = self.mat_id[name]
            self.model.geom_rgba[gid] = [1.0, 1.0, 1.0, 1.0]
            self.model.geom_friction[gid][0] = get_surface(name).mu


def _add_sun(spec: mujoco.MjSpec) -> None:
    spec.worldbody.add_light(
        name="woi_sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[0.3, 0.2, -1.0],
        diffuse=[0.7, 0.7, 0.7], specular=[0.3, 0.3, 0.3], castshadow=False,
    )


def own_tile_spec(surfaces: tuple[str, ...], cfg: SynthConfig) -> mujoco.MjSpec:
    """A small MjSpec: a row of friction tiles along +x, one per surface, a sky and a sun.

    The fallback when the project's G1 scene is not wanted: the robot body is not needed in view,
    only the floor the head camera sees.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "woi_synth_tiles"
    spec.visual.global_.fovy = cfg.fovy_deg
    for k in range(len(surfaces)):
        spec.worldbody.add_geom(
            name=f"tile_{k:03d}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[cfg.tile_length / 2, cfg.tile_width / 2, 0.01],
            pos=[(k + 0.5) * cfg.tile_length, 0.0, -0.01],
        )
    return spec


def g1_scene_spec(tile_length: float = 2.0) -> mujoco.MjSpec:
    """woi.assets.scene's G1 on friction tiles (collision geoms only; the robot is hidden later).

    MuJoCo restarts a box's texture coordinates on every face, so a texture shows a seam at every
    tile edge; tiles of `tile_length` (default 2 m instead of the policy's 0.5 m) with a whole
    number of texture copies per tile keep the texture's real-world scale (≈ 1 m per copy)."""
    from woi.assets import scene as g1_scene

    base = g1_scene.PAPER_SCENE
    tiles = replace(base.tiles, length=tile_length, count=max(8, int(math.ceil(32.0 / tile_length))))
    return g1_scene.build_spec(g1_scene.with_overrides(base, tiles=tiles), visual=False)


@dataclass
class CameraPose:
    height: float
    lookahead: float
    pitch_deg: float
    yaw_deg: float
    x: float  # camera foot point
    y: float

    def gaze(self) -> tuple[float, float]:
        yaw = math.radians(self.yaw_deg)
        return self.x + self.lookahead * math.cos(yaw), self.y + self.lookahead * math.sin(yaw)


@dataclass
class TileInfo:
    geom_id: int
    x0: float
    x1: float
    y_half: float


def _camera_quat(pitch_deg: float) -> np.ndarray:
    """Orientation (in the torso frame) of a camera looking forward (+x) and `pitch` below it:
    image x-axis = -y, image up-axis = (sin p, 0, cos p); MuJoCo cameras look along -z."""
    p = math.radians(pitch_deg)
    x = np.array([0.0, -1.0, 0.0])
    y = np.array([math.sin(p), 0.0, math.cos(p)])
    mat = np.stack([x, y, np.cross(x, y)], axis=1)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, mat.reshape(-1))
    return q


class TerrainRenderer:
    """Renders labeled egocentric views of textured friction tiles.

    scene="g1": the project's G1 scene; each scene paints *every* tile with one surface (the tiles
    are 0.5 m, shorter than the view) and views come from the robot's own `head_camera`, placed by
    moving the robot's floating base and re-pitching the camera; the robot is made invisible (it
    would only show as collision capsules). scene="own": one long tile per surface and a free camera.
    """

    def __init__(self, cfg: SynthConfig = SynthConfig(), surfaces: tuple[str, ...] = SURFACE_NAMES):
        self.cfg = cfg
        self.surfaces = tuple(canonical_name(s) for s in surfaces)
        spec = g1_scene_spec(cfg.g1_tile_length) if cfg.scene == "g1" else own_tile_spec(self.surfaces, cfg)
        spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, cfg.image_size)
        spec.visual.global_.offheight = max(spec.visual.global_.offheight, cfg.image_size)
        self.looks = SurfaceLooks(spec, cfg.texture_size, self.surfaces)
        _add_sun(spec)
        self.model = spec.compile()
        self.looks.bind(self.model)
        self.data = mujoco.MjData(self.model)
        m = self.model
        tile_ids = sorted((i for i in range(m.ngeom) if (m.geom(i).name or "").startswith("tile_")),
                          key=lambda i: m.geom(i).name)
        if not tile_ids:
            raise ValueError("scene has no tile_### geoms")
        mujoco.mj_forward(m, self.data)
        self.tiles = [TileInfo(g, float(self.data.geom_xpos[g][0] - m.geom_size[g][0]),
                               float(self.data.geom_xpos[g][0] + m.geom_size[g][0]), float(m.geom_size[g][1]))
                      for g in tile_ids]
        if cfg.scene == "g1":
            self.cam_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "head_camera")
            if self.cam_id < 0:
                raise ValueError("G1 scene has no camera named head_camera")
            tiles = set(tile_ids)
            for g in range(m.ngeom):  # hide the robot: only the floor is of interest
                if g not in tiles:
                    m.geom_rgba[g, 3] = 0.0
                    m.geom_matid[g] = -1
            self.free_qadr = int(m.jnt_qposadr[np.flatnonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_FREE)[0]])
        else:
            self.looks.assign(tile_ids, self.surfaces)
        self.renderer = Renderer(m, cfg.image_size, cfg.image_size)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE

    # -- appearance --
    def show_surface(self, surface: str, tex_seed: int) -> tuple[int, dict]:
        """Paint `surface` for `tex_seed`; return the tile to look at and the look parameters."""
        look = self.looks.paint(surface, tex_seed, self.renderer, self.cfg.texrepeat_per_m,
                                self.cfg.g1_tile_length if self.cfg.scene == "g1" else None)
        if self.cfg.scene == "g1":
            self.looks.assign([t.geom_id for t in self.tiles], [surface] * len(self.tiles))
            # stand 4 m in, so the whole view (≤ ~20 m ahead at the shallowest pitch) is on tiles
            start = min(range(len(self.tiles)), key=lambda k: abs(self.tiles[k].x0 - (self.tiles[0].x0 + 4.0)))
            return start, look
        return self.surfaces.index(canonical_name(surface)), look

    def set_lighting(self, light_seed: int) -> dict:
        cfg, m = self.cfg, self.model
        rng = np.random.default_rng([light_seed, 23])
        el = math.radians(rng.uniform(*cfg.light_elevation_deg))
        az = rng.uniform(0, 2 * math.pi)
        direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
        diffuse = rng.uniform(*cfg.light_diffuse)
        tint = 1 + rng.uniform(-cfg.colour_temp_jitter, cfg.colour_temp_jitter) * np.array([1.0, 0.0, -1.0])
        ambient = rng.uniform(*cfg.ambient)
        for i in range(m.nlight):
            m.light_dir[i] = direction
            m.light_diffuse[i] = np.clip(diffuse * tint, 0, 1)
        m.vis.headlight.ambient[:] = ambient
        m.vis.headlight.diffuse[:] = 0.15
        return {"light_elevation_deg": math.degrees(el), "light_azimuth_deg": math.degrees(az),
                "light_diffuse": float(diffuse), "ambient": float(ambient)}

    # -- camera --
    def sample_pose(self, tile: int, rng: np.random.Generator) -> CameraPose:
        cfg, t = self.cfg, self.tiles[tile]
        h = rng.uniform(*cfg.cam_height)
        d = rng.uniform(*cfg.lookahead)
        pitch = float(np.clip(math.degrees(math.atan2(h, d)), *cfg.pitch_limits_deg))
        d = h / math.tan(math.radians(pitch))  # keep geometry consistent after clipping
        yaw = rng.uniform(-cfg.yaw_deg, cfg.yaw_deg)
        x = t.x0 + rng.uniform(0.05, min(0.5, t.x1 - t.x0))
        y = rng.uniform(-0.3, 0.3) * min(t.y_half, 3.0)
        return CameraPose(float(h), float(d), pitch, float(yaw), float(x), float(y))

    def tile_at(self, x: float, y: float) -> int | None:
        for k, t in enumerate(self.tiles):
            if t.x0 <= x < t.x1 and abs(y) <= t.y_half:
                return k
        return None

    def _place_robot(self, pose: CameraPose) -> None:
        """Yaw the robot, pitch its head camera, then shift the base so the camera is at the pose."""
        m, d, a = self.model, self.data, self.free_qadr
        m.cam_quat[self.cam_id] = _camera_quat(pose.pitch_deg)
        half = math.radians(pose.yaw_deg) / 2
        d.qpos[a + 3:a + 7] = [math.cos(half), 0.0, 0.0, math.sin(half)]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        d.qpos[a:a + 3] += np.array([pose.x, pose.y, pose.height]) - d.cam_xpos[self.cam_id]
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)

    def camera_gaze(self) -> tuple[float, float, float]:
        """Where the head camera's optical axis meets the floor (x, y) and its height (G1 scene)."""
        pos, mat = self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id].reshape(3, 3)
        fwd = -mat[:, 2]
        s = -pos[2] / fwd[2]
        return float(pos[0] + s * fwd[0]), float(pos[1] + s * fwd[1]), float(pos[2])

    def render(self, pose: CameraPose) -> np.ndarray:
        if self.cfg.scene == "g1":
            self._place_robot(pose)
            return self.renderer.render(self.data, self.cam_id)
        gx, gy = pose.gaze()
        self._cam.lookat[:] = [gx, gy, 0.0]
        self._cam.distance = math.hypot(pose.height, pose.lookahead)
        self._cam.azimuth = pose.yaw_deg
        self._cam.elevation = -pose.pitch_deg
        return self.renderer.render(self.data, self._cam)

    def close(self) -> None:
        self.renderer.close()


def _scene_source(seed: int, surface: str, scene: int) -> str:
    return f"synth-s{seed}-{surface}-{scene:04d}"


def generate(out_dir: str | Path, cfg: SynthConfig = SynthConfig(), split: SplitConfig | None = SplitConfig(),
             progress: bool = True) -> Manifest:
    """Render `cfg.per_surface` images of every surface into `out_dir/images/` and write
    `out_dir/manifest.jsonl` (split by scene when `split` is given). Returns the manifest."""
    from tqdm import tqdm

    from woi.data.images import save_image

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    tr = TerrainRenderer(cfg)
    rows: list[ManifestRow] = []
    n_scenes = math.ceil(cfg.per_surface / cfg.views_per_scene)
    bar = tqdm(total=cfg.per_surface * len(tr.surfaces), desc="render", unit="img", disable=not progress)
    try:
        for k, surface in enumerate(tr.surfaces):
            done = 0
            for scene in range(n_scenes):
                # Distinct seeds per (global seed, surface, scene): held-out scenes are unseen seeds.
                ss = np.random.SeedSequence([cfg.seed, k, scene])
                tex_seed, light_seed, pose_seed = (int(x) for x in ss.generate_state(3))
                tile, look = tr.show_surface(surface, tex_seed)
                light = tr.set_lighting(light_seed)
                rng = np.random.default_rng(pose_seed)
                source = _scene_source(cfg.seed, surface, scene)
                for v in range(min(cfg.views_per_scene, cfg.per_surface - done)):
                    pose = tr.sample_pose(tile, rng)
                    img = tr.render(pose)
                    # every tile under the view carries `surface` (g1: all tiles; own: a 20 m tile)
                    gaze = tr.camera_gaze()[:2] if cfg.scene == "g1" else pose.gaze()
                    if tr.tile_at(*gaze) is None:
                        raise RuntimeError(f"gaze point {gaze} is off the floor; check SynthConfig")
                    label_surface = surface
                    rel = f"images/{source}-v{v:02d}.png"
                    save_image(out / rel, img)
                    rows.append(ManifestRow(
                        image=rel, surface=label_surface, mu=get_surface(label_surface).mu,
                        source_id=source, licence=cfg.licence,
                        provenance=f"woi.data.synthetic seed={cfg.seed} scene={scene} view={v}",
                        meta={"tex_seed": tex_seed, "light_seed": light_seed, **asdict(pose), **look, **light},
                    ))
                    done += 1
                    bar.update(1)
    finally:
        bar.close()
        tr.close()
    if split is not None:
        split_by_source(rows, split)
    manifest = Manifest(rows, out)
    manifest.write(out / "manifest.jsonl")
    return manifest
