"""Rigid-body drop with Blender's Bullet world (bpy): simulate, settle test, drop the misfits.

Each simulation runs in a fresh, empty Blender scene holding only the floor box (passive)
and the objects (active, convex-hull shapes), stepped frame by frame with
``scene.frame_set``. After every frame the settle test looks back one window
(``settle_window_s``): an object is at rest when none of its hull vertices moved more than
``settle_mm`` from where it was at the window's start, at any frame of the window (absolute
motion, so slow creep and rocking both count). The run stops as soon as every object is at
rest or off the floor, or at ``max_time_s``.

:func:`drop` repeats the simulation from the same start poses without the objects that left
the floor or never came to rest, until every remaining object rests (removing an object
can change how the others land, so the kept poses always come from a clean run), and draws
new start poses when fewer than ``min_objects`` remain.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import bpy
import mathutils
import numpy as np

from blender_jobs import _bpy_scene as bs
from nerfpose.geometry import make_pose
from nerfpose.farm.plan_scenes import bounding_sphere, max_motion, sample_drop_poses
from nerfpose.spec.seeding import rng_for

FLOOR_THICKNESS_M = 0.2  # a thick box: Bullet handles thin boxes and large margins poorly
LEFT_FLOOR_BELOW_M = 0.02  # centre this far under the floor surface: it fell off the edge


@dataclass
class Body:
    """One object to drop: mesh in metres (object frame), hull points, mass and start pose."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    hull: np.ndarray
    mass_kg: float
    T_start: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass
class SimResult:
    """How one simulation ended: per body its status, final pose, pose one window earlier and
    its largest motion in the last window (metres)."""

    status: list[str]  # "rest", "left_floor" or "not_settled"
    T_final: list[np.ndarray]
    T_window_start: list[np.ndarray]
    motion_m: list[float]
    time_s: float
    frames: int


@dataclass
class DropResult:
    kept: list[int]  # indices into the bodies of the accepted attempt
    T_world_obj: list[np.ndarray]  # final poses of the kept bodies
    sim: SimResult  # the clean run the kept poses come from
    attempt: int
    dropped: list[dict]  # {"index", "name", "reason", "detail", "attempt"}, in the order removed
    runs: int  # simulations run in all
    sim_seconds: float  # wall time spent simulating


def _matrix(obj: bpy.types.Object) -> np.ndarray:
    return np.array(obj.matrix_world, dtype=np.float64)


def _add_rigid_body(obj: bpy.types.Object, kind: str) -> bpy.types.RigidBodyObject:
    with bpy.context.temp_override(object=obj, active_object=obj, selected_objects=[obj]):
        bpy.ops.rigidbody.object_add(type=kind)
    return obj.rigid_body


def _floor_box(size: float, T_world_floor: np.ndarray, physics: dict) -> bpy.types.Object:
    # Blender's BOX shape is the mesh's bounding box centred on the object origin, so the
    # mesh is centred and the object sits half a thickness below the floor surface.
    h, t = size / 2.0, FLOOR_THICKNESS_M / 2.0
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-t, t)])
    f = np.array([[0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6], [0, 1, 5], [0, 5, 4],
                  [2, 6, 7], [2, 7, 3], [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5]])
    floor = bs.mesh_object("floor_collider", v, f)
    T = np.asarray(T_world_floor) @ make_pose(np.eye(3), [0.0, 0.0, -t])
    floor.matrix_world = mathutils.Matrix(T.tolist())
    rb = _add_rigid_body(floor, "PASSIVE")
    rb.collision_shape = "BOX"
    rb.friction = physics["friction"]
    rb.restitution = physics["restitution"]
    rb.use_margin = True
    rb.collision_margin = physics["collision_margin_m"]
    return floor


def simulate(bodies: list[Body], physics: dict, T_world_floor: np.ndarray, floor_size: float) -> SimResult:
    """Drop ``bodies`` from their start poses in a fresh scene; see the module docstring."""
    scene = bs.reset_scene()
    fps = int(physics["fps"])
    bs.set_exact(scene.render, "fps", fps, "physics.fps")
    scene.render.fps_base = 1.0
    bpy.ops.rigidbody.world_add()
    world = scene.rigidbody_world
    bs.set_exact(world, "substeps_per_frame", int(physics["substeps"]), "physics.substeps")
    bs.set_exact(world, "solver_iterations", int(physics["solver_iterations"]), "physics.solver_iterations")
    max_frames = int(round(physics["max_time_s"] * fps))
    window = max(1, int(round(physics["settle_window_s"] * fps)))
    world.point_cache.frame_start = scene.frame_start = 0
    bs.set_exact(world.point_cache, "frame_end", max_frames + 1, "physics.max_time_s")
    bs.set_exact(scene, "frame_end", max_frames + 1, "physics.max_time_s")
    _floor_box(floor_size, T_world_floor, physics)
    objs = []
    for b in bodies:
        obj = bs.mesh_object(b.name, b.vertices, b.faces)
        obj.rotation_mode = "QUATERNION"
        obj.matrix_world = mathutils.Matrix(np.asarray(b.T_start).tolist())
        rb = _add_rigid_body(obj, "ACTIVE")
        rb.collision_shape = "CONVEX_HULL"
        bs.set_exact(rb, "mass", float(b.mass_kg), f"{b.name} mass_kg")
        rb.friction = physics["friction"]
        rb.restitution = physics["restitution"]
        rb.linear_damping = physics["linear_damping"]
        rb.angular_damping = physics["angular_damping"]
        rb.use_margin = True
        rb.collision_margin = physics["collision_margin_m"]
        # Bullet sleeping: a body (island) slower than both thresholds for 2 s freezes. It
        # stands in for rolling resistance, which Blender's Bullet lacks: polygonal hulls of
        # revolved glassware otherwise rock and roll on the solver's noise (measured: a
        # cylinder laid at rest on its side rolls off at 2-4 cm/s even with angular damping
        # 0.99), and bodies leaning on each other creep. The settle test still decides.
        rb.use_deactivation = bool(physics["sleep"])
        rb.deactivate_linear_velocity = physics["sleep_linear_m_s"]
        rb.deactivate_angular_velocity = physics["sleep_angular_rad_s"]
        objs.append(obj)
    T_floor_world = np.linalg.inv(T_world_floor)
    half = floor_size / 2.0
    history: list[list[np.ndarray]] = []  # per frame, per body
    scene.frame_set(0)
    history.append([_matrix(o) for o in objs])
    status = ["moving"] * len(bodies)
    motion = [float("inf")] * len(bodies)
    frame = 0
    for frame in range(1, max_frames + 1):
        scene.frame_set(frame)
        poses = [_matrix(o) for o in objs]
        history.append(poses)
        for i, T in enumerate(poses):
            if status[i] == "left_floor":
                continue
            c = T_floor_world[:3, :3] @ T[:3, 3] + T_floor_world[:3, 3]
            if abs(c[0]) > half or abs(c[1]) > half or c[2] < -LEFT_FLOOR_BELOW_M:
                status[i] = "left_floor"
        if frame < window:
            continue
        for i in range(len(bodies)):
            if status[i] == "left_floor":
                continue
            start = history[frame - window][i]
            motion[i] = max(max_motion(start, history[f][i], bodies[i].hull) for f in range(frame - window + 1, frame + 1))
            status[i] = "rest" if motion[i] < physics["settle_mm"] / 1000.0 else "moving"
        if all(s != "moving" for s in status):
            break
    status = ["not_settled" if s == "moving" else s for s in status]
    start_frame = max(0, frame - window)
    return SimResult(status=status, T_final=history[frame], T_window_start=history[start_frame],
                     motion_m=motion, time_s=frame / fps, frames=frame)


def drop(bodies: list[Body], physics: dict, T_world_floor: np.ndarray, floor_size: float, seed: int,
         log=print, first_attempt: int = 0) -> DropResult | None:
    """Place, simulate and prune until every kept body rests; None after ``max_redraws`` redraws.

    Attempt ``a`` draws its start poses from ``rng_for(seed, "placement", a)``, so a redraw
    never repeats a placement and the whole drop is reproducible from the scene seed.
    """
    spheres = [bounding_sphere(b.vertices) for b in bodies]
    dropped: list[dict] = []
    runs, seconds = 0, 0.0
    for attempt in range(first_attempt, physics["max_redraws"] + 1):
        starts = sample_drop_poses(spheres, physics, T_world_floor, rng_for(seed, "placement", attempt))
        active = list(range(len(bodies)))
        while True:
            t0 = time.perf_counter()
            sim = simulate([replace(bodies[i], T_start=starts[i]) for i in active], physics, T_world_floor, floor_size)
            seconds += time.perf_counter() - t0
            runs += 1
            bad = [(i, s) for i, s in zip(active, sim.status) if s != "rest"]
            for i, s in bad:
                j = active.index(i)
                reason = ("left the floor" if s == "left_floor" else
                          f"not at rest after {physics['max_time_s']} s (moved {sim.motion_m[j] * 1000:.2f} mm in the last "
                          f"{physics['settle_window_s']} s)")
                log(f"attempt {attempt}: removed {bodies[i].name}: {reason}")
                dropped.append({"index": i, "name": bodies[i].name, "reason": s, "detail": reason, "attempt": attempt})
            if not bad:
                break
            active = [i for i in active if i not in {b for b, _ in bad}]
            if len(active) < physics["min_objects"]:
                break
        if len(active) >= physics["min_objects"] and not bad:
            return DropResult(kept=active, T_world_obj=sim.T_final, sim=sim, attempt=attempt, dropped=dropped,
                              runs=runs, sim_seconds=seconds)
        log(f"attempt {attempt}: only {len(active)} object(s) left (scenes.physics.min_objects = {physics['min_objects']}): redrawing")
    return None
