"""Synthetic egocentric terrain images rendered in MuJoCo from a G1-head-like camera.

The scene is a row of friction tiles along +x (geoms `tile_000`, `tile_001`, ...; each tile's
friction is its surface's μ), each textured with a procedural texture of its surface
(woi.data.textures). Images are grouped into *scenes*: one scene is one surface with one texture
seed and one lighting seed, seen from several camera poses. Scenes are the `source_id` of the
manifest, so a split by source holds out whole texture + lighting seeds, never single frames.

Camera: the G1's head is ~1.2 m high; the camera is pitched down so its gaze meets the ground
0.7–1.5 m ahead (pitch = atan(h / d), which falls in the 30–60° band), with some yaw. Tiles are
long enough (default 6 m) that the whole view lies on the tile being labeled; the label is the
tile under the gaze point.

Texture edits do not recompile the model: one texture slot per tile is allocated at build time
and its `tex_data` is rewritten and re-uploaded per scene, which keeps rendering fast.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from woi.sim.render import Renderer  # sets MUJOCO_GL before mujoco is imported

import mujoco  # noqa: E402

from woi.data.manifest import Manifest, ManifestRow, SplitConfig, split_by_source
from woi.data.surfaces import SURFACE_NAMES, canonical_name, get_surface
from woi.data.textures import TextureConfig, make_texture, material_for


@dataclass(frozen=True)
class SynthConfig:
    image_size: int = 96  # square images, the CNN's input size
    per_surface: int = 200  # images per surface
    views_per_scene: int = 5  # camera poses per (texture seed, lighting seed)
    seed: int = 0
    tile_length: float = 6.0  # m along +x
    tile_width: float = 6.0  # m along y
    cam_height: tuple[float, float] = (1.15, 1.25)  # m, G1 head height
    lookahead: tuple[float, float] = (0.7, 1.5)  # m from the camera's foot to the gaze point
    pitch_limits_deg: tuple[float, float] = (30.0, 60.0)  # pitch = atan(h/d) is clipped to this
    yaw_deg: float = 25.0  # ± yaw around the walking direction
    fovy_deg: float = 45.0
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


# ---- scene -----------------------------------------------------------------------------------


def own_tile_spec(surfaces: tuple[str, ...], cfg: SynthConfig) -> mujoco.MjSpec:
    """A small MjSpec: a row of textured friction tiles, one per surface, plus sky and a sun.

    Used when the project's G1 scene (woi.assets.scene) is unavailable; the robot body is not
    needed in view, only the floor the head camera sees.
    """
    spec = mujoco.MjSpec()
    spec.modelname = "woi_synth_tiles"
    spec.visual.global_.fovy = cfg.fovy_deg
    spec.visual.global_.offwidth = max(640, cfg.image_size)
    spec.visual.global_.offheight = max(480, cfg.image_size)
    spec.add_texture(
        name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.6, 0.7, 0.85], rgb2=[0.15, 0.2, 0.3], width=64, height=64,
    )
    for k, name in enumerate(surfaces):
        _add_tile_look(spec, k, cfg)
        geom = spec.worldbody.add_geom(
            name=f"tile_{k:03d}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[cfg.tile_length / 2, cfg.tile_width / 2, 0.01],
            pos=[(k + 0.5) * cfg.tile_length, 0.0, -0.01],
        )
        geom.material = f"tile_mat_{k:03d}"
        geom.friction = [get_surface(name).mu, 0.005, 0.0001]
    spec.worldbody.add_light(
        name="sun", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, dir=[0.3, 0.2, -1.0],
        diffuse=[0.7, 0.7, 0.7], specular=[0.3, 0.3, 0.3], castshadow=False,
    )
    return spec


def _add_tile_look(spec: mujoco.MjSpec, k: int, cfg: SynthConfig) -> None:
    # A checker of the right size reserves the texture memory; its pixels are replaced per scene.
    spec.add_texture(
        name=f"tile_tex_{k:03d}", type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=cfg.texture_size, height=cfg.texture_size,
        rgb1=[0.5, 0.5, 0.5], rgb2=[0.4, 0.4, 0.4],
    )
    mat = spec.add_material(name=f"tile_mat_{k:03d}", texuniform=True, texrepeat=[1.0, 1.0])
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"tile_tex_{k:03d}"


def texture_g1_tiles(spec: mujoco.MjSpec, surfaces: tuple[str, ...], cfg: SynthConfig) -> mujoco.MjSpec:
    """Give the tiles of an existing scene spec (geoms `tile_###`) our per-surface materials."""
    tiles = sorted((g for g in spec.geoms if g.name.startswith("tile_")), key=lambda g: g.name)
    if len(tiles) < len(surfaces):
        raise ValueError(f"scene has {len(tiles)} tile geoms, need {len(surfaces)} (one per surface)")
    for k, (geom, name) in enumerate(zip(tiles, surfaces)):
        _add_tile_look(spec, k, cfg)
        geom.material = f"tile_mat_{k:03d}"
        geom.friction = [get_surface(name).mu, 0.005, 0.0001]
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, cfg.image_size)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, cfg.image_size)
    return spec


@dataclass
class TileInfo:
    geom_id: int
    mat_id: int
    tex_id: int
    x0: float
    x1: float
    y_half: float
    surface: str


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


class TerrainRenderer:
    """Renders labeled egocentric views of textured friction tiles."""

    def __init__(self, cfg: SynthConfig = SynthConfig(), spec: mujoco.MjSpec | None = None,
                 surfaces: tuple[str, ...] = SURFACE_NAMES):
        self.cfg = cfg
        self.surfaces = tuple(canonical_name(s) for s in surfaces)
        spec = own_tile_spec(self.surfaces, cfg) if spec is None else texture_g1_tiles(spec, self.surfaces, cfg)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.tiles: list[TileInfo] = []
        for k, name in enumerate(self.surfaces):
            gid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"tile_{k:03d}")
            if gid < 0:  # G1 scenes may name tiles differently; we textured them in name order
                gid = sorted(
                    (i for i in range(self.model.ngeom) if (self.model.geom(i).name or "").startswith("tile_")),
                    key=lambda i: self.model.geom(i).name,
                )[k]
            cx, cy = self.data.geom_xpos[gid][:2]
            hx, hy = self.model.geom_size[gid][:2]
            self.tiles.append(TileInfo(
                gid,
                mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, f"tile_mat_{k:03d}"),
                mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_TEXTURE, f"tile_tex_{k:03d}"),
                float(cx - hx), float(cx + hx), float(hy), name,
            ))
        self.renderer = Renderer(self.model, cfg.image_size, cfg.image_size)
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FREE

    # -- appearance --
    def set_texture(self, tile: int, surface: str, tex_seed: int) -> dict:
        t = self.tiles[tile]
        rng = np.random.default_rng([tex_seed, 11])
        img = make_texture(surface, tex_seed, TextureConfig(size=self.cfg.texture_size))
        adr = self.model.tex_adr[t.tex_id]
        n = self.model.tex_width[t.tex_id] * self.model.tex_height[t.tex_id] * self.model.tex_nchannel[t.tex_id]
        self.model.tex_data[adr:adr + n] = img.reshape(-1)
        self.renderer.upload_texture(t.tex_id)
        look = material_for(surface, tex_seed)
        rep = float(rng.uniform(*self.cfg.texrepeat_per_m))
        self.model.mat_texrepeat[t.mat_id] = [rep, rep]
        self.model.mat_specular[t.mat_id] = look.specular
        self.model.mat_shininess[t.mat_id] = look.shininess
        self.model.mat_reflectance[t.mat_id] = look.reflectance
        return {"texrepeat": rep, **asdict(look)}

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
        x = t.x0 + rng.uniform(0.05, 0.5)
        y = rng.uniform(-0.3, 0.3) * t.y_half
        return CameraPose(float(h), float(d), pitch, float(yaw), float(x), float(y))

    def tile_at(self, x: float, y: float) -> int | None:
        for k, t in enumerate(self.tiles):
            if t.x0 <= x < t.x1 and abs(y) <= t.y_half:
                return k
        return None

    def render(self, pose: CameraPose) -> np.ndarray:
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


def _build_spec_from_project_scene() -> mujoco.MjSpec | None:
    """The project's G1-on-tiles spec if woi.assets.scene provides one, else None."""
    try:
        from woi.assets import scene as scene_mod  # written by the assets engineer
    except Exception:
        return None
    fn = getattr(scene_mod, "build_scene_spec", None) or getattr(scene_mod, "g1_scene_spec", None)
    if fn is None:
        return None
    try:
        return fn(num_tiles=len(SURFACE_NAMES))
    except TypeError:
        return fn()


def generate(out_dir: str | Path, cfg: SynthConfig = SynthConfig(), split: SplitConfig | None = SplitConfig(),
             use_project_scene: bool = False, progress: bool = True) -> Manifest:
    """Render `cfg.per_surface` images of every surface into `out_dir/images/` and write
    `out_dir/manifest.jsonl` (split by scene when `split` is given). Returns the manifest."""
    from tqdm import tqdm

    from woi.data.images import save_image

    out = Path(out_dir)
    (out / "images").mkdir(parents=True, exist_ok=True)
    spec = _build_spec_from_project_scene() if use_project_scene else None
    tr = TerrainRenderer(cfg, spec=spec)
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
                look = tr.set_texture(k, surface, tex_seed)
                light = tr.set_lighting(light_seed)
                rng = np.random.default_rng(pose_seed)
                source = _scene_source(cfg.seed, surface, scene)
                for v in range(min(cfg.views_per_scene, cfg.per_surface - done)):
                    pose = tr.sample_pose(k, rng)
                    gaze_tile = tr.tile_at(*pose.gaze())
                    label_surface = tr.surfaces[gaze_tile] if gaze_tile is not None else surface
                    img = tr.render(pose)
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
