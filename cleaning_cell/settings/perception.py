"""The config layer of core/perception: cell.yaml's camera and perception.yaml's localisation,
segmentation and visibility sections -> CameraModel and the params dataclasses; a StainObserver
of both files."""
from __future__ import annotations

import math

from cleaning_cell.config import Config, ConfigError
from cleaning_cell.core.geometry.mesh import PartMesh
from cleaning_cell.core.geometry.transforms import make_transform
from cleaning_cell.core.perception.camera_model import CameraModel, camera_pose_from_eye_target
from cleaning_cell.core.perception.grasp_fusion import GraspFusion
from cleaning_cell.core.perception.localisation import LocalisationParams
from cleaning_cell.core.perception.observation import StainObserver
from cleaning_cell.core.perception.stain_segmentation import SegmentationParams
from cleaning_cell.core.perception.triangle_passes import VisibilityParams
from cleaning_cell.settings.kinematics import load_robot


def camera_from_config(cfg: Config) -> CameraModel:
    """The cell camera from the ``camera:`` section of cell.yaml."""
    w = cfg.get_int('camera.width', lo=1, hi=10000)
    h = cfg.get_int('camera.height', lo=1, hi=10000)
    near = cfg.get_float('camera.near', lo=1e-4, hi=100.0)
    far = cfg.get_float('camera.far', lo=1e-3, hi=1000.0)
    if far <= near:
        raise ConfigError(f'{cfg.source}: field \'camera.far\': {far} must exceed near {near}')
    try:
        T = camera_pose_from_eye_target(cfg.get_vector('camera.eye', 3),
                                        cfg.get_vector('camera.target', 3))
    except ValueError as exc:
        raise ConfigError(f'{cfg.source}: fields camera.eye/camera.target: {exc}') from None
    return CameraModel(w, h, cfg.get_float('camera.fx', lo=1e-3),
                       cfg.get_float('camera.fy', lo=1e-3), cfg.get_float('camera.cx'),
                       cfg.get_float('camera.cy'), near, far, T)


def localisation_from_config(cfg: Config, section: str = 'localisation') -> LocalisationParams:
    """Every field from ``section`` of a config (missing fields keep defaults)."""
    d = LocalisationParams()
    kw: dict = {}
    for name, default in d.__dict__.items():
        key = f'{section}.{name}'
        if not cfg.has(key):
            continue
        if isinstance(default, tuple):
            kw[name] = tuple(cfg.get_vector(key, 3))
        elif isinstance(default, int):
            kw[name] = cfg.get_int(key, lo=0 if name == 'seed' else 1)
        else:
            kw[name] = cfg.get_float(key, lo=0.0)
    return LocalisationParams(**kw)


def segmentation_from_config(cfg: Config, section: str = 'segmentation') -> SegmentationParams:
    """Fields from ``section`` of a config (missing fields keep their defaults)."""
    d = SegmentationParams()
    f = f'{section}.'
    return SegmentationParams(
        n_clusters=cfg.get_int(f + 'n_clusters', d.n_clusters, lo=2, hi=16),
        seed=cfg.get_int(f + 'seed', d.seed, lo=0),
        attempts=cfg.get_int(f + 'attempts', d.attempts, lo=1, hi=100),
        min_separation=cfg.get_float(f + 'min_separation', d.min_separation, lo=0.0),
        min_gap_ratio=cfg.get_float(f + 'min_gap_ratio', d.min_gap_ratio, lo=0.0),
        min_brightness=cfg.get_float(f + 'min_brightness', d.min_brightness, lo=0.0),
        max_pixels=cfg.get_int(f + 'max_pixels', d.max_pixels, lo=100),
        shading_correction=cfg.get_bool(f + 'shading_correction', d.shading_correction),
        colour_space=cfg.get_str(f + 'colour_space', d.colour_space, choices=('rgb', 'log_rgb')))


def visibility_from_config(cfg: Config, sigma_at_1m: float, section: str = 'visibility'
                           ) -> VisibilityParams:
    """Fields from ``section`` of a config; the noise model from the camera's."""
    d = VisibilityParams()
    f = f'{section}.'
    return VisibilityParams(
        sigma_at_1m=float(sigma_at_1m),
        k_sigma=cfg.get_float(f + 'k_sigma', d.k_sigma, lo=0.0),
        min_tolerance=cfg.get_float(f + 'min_tolerance', d.min_tolerance, lo=0.0),
        pose_margin=cfg.get_float(f + 'pose_margin', d.pose_margin, lo=0.0),
        max_view_angle_deg=cfg.get_float(f + 'max_view_angle_deg', d.max_view_angle_deg,
                                         lo=0.0, hi=90.0))


def stain_observer(mesh: PartMesh, perception: Config, cell: Config) -> StainObserver:
    """A StainObserver from perception.yaml and cell.yaml (camera, grasp, both arms)."""
    return StainObserver(
        mesh, camera_from_config(cell), localisation_from_config(perception),
        segmentation_from_config(perception),
        visibility_from_config(perception,
                               cell.get_float('camera.depth_noise_sigma_at_1m', lo=0.0)),
        {arm: load_robot(arm, cell) for arm in ('holder', 'cleaner')},
        make_transform(cell.get_vector('grasp.xyz', 3), cell.get_vector('grasp.rpy', 3)),
        keep_palette=perception.get_bool('segmentation.keep_palette', True),
        fusion=grasp_fusion_from_config(perception))


def grasp_fusion_from_config(perception: Config) -> GraspFusion | None:
    """perception.yaml ``grasp_fusion`` (enabled, slip_distance m, slip_angle_deg); None when
    it is off."""
    if not perception.get_bool('grasp_fusion.enabled', False):
        return None
    return GraspFusion(perception.get_float('grasp_fusion.slip_distance', 0.01, lo=1e-4, hi=1.0),
                       math.radians(perception.get_float('grasp_fusion.slip_angle_deg', 3.0,
                                                         lo=0.01, hi=90.0)))
