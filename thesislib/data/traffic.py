"""SynthRoad traffic: vehicle sampling and the dynamics of a continuous drive.

The ego camera drives along +Z in one of its direction's lanes; every other vehicle has its
own desired speed, follows the vehicle ahead in its lane (it slows down rather than
collide), sometimes changes to a free neighbouring lane of its direction (more often when
blocked), and enters or leaves a window around the ego: faster vehicles of the ego's
direction enter from behind and overtake, slower ones appear ahead and are overtaken,
oncoming ones appear far ahead in the other direction's lanes. One step is one frame at
``FRAME_RATE``; all randomness comes from one generator consumed in a fixed order, so the
drive is a deterministic function of its seed and time (DESIGN.md, "Data", item 1). The
tracking chapter's MOT sequences come from here (§3.1.3, §4.2.3).
"""
from __future__ import annotations

import numpy as np

from thesislib.data.scene import FRAME_RATE, RoadLayout, Vehicle, vehicle_dims

BEHIND = 40.0  # m behind the camera that vehicles are kept (room to overtake from)
AHEAD_MARGIN = 15.0  # m beyond max_range where vehicles enter
EGO_LENGTH = 4.5  # m; the camera sits about 1.5 m behind the ego's front bumper
LATERAL_SPEED = 1.2  # m/s during a lane change (about 3 s per lane)
ONCOMING_SPEED = (8.0, 16.0)  # m/s
_PALETTE = np.array([
    (0.92, 0.92, 0.92), (0.08, 0.08, 0.09), (0.62, 0.63, 0.66), (0.35, 0.36, 0.38),
    (0.65, 0.08, 0.07), (0.10, 0.20, 0.50), (0.12, 0.30, 0.18), (0.80, 0.72, 0.55),
    (0.90, 0.70, 0.10), (0.45, 0.15, 0.35), (0.20, 0.55, 0.75), (0.85, 0.35, 0.10),
])


def _heading(direction: int, vx: float, speed: float) -> float:
    """Yaw (from +Z towards +X) of a vehicle moving forward at ``speed`` and sideways at ``vx``."""
    return float(np.arctan2(vx, direction * max(speed, 0.1)))


class Traffic:
    """The vehicles around the ego and the ego's own position, stepped one frame at a time.

    Args:
        layout: the road.
        options: a ``SceneOptions``.
        rng: the drive's generator (this object consumes it).
        cam_z: the ego camera's starting position along the road.
    """

    def __init__(self, layout: RoadLayout, options, rng: np.random.Generator, cam_z: float = 0.0):
        self.layout, self.options, self.rng = layout, options, rng
        same = range(layout.num_oncoming, layout.num_lanes)
        self.ego_lane = int(rng.choice(list(same)))
        self.ego_desired = float(rng.uniform(*options.ego_speed))
        self.ego_speed = self.ego_desired
        self.cam_x, self.cam_z = layout.lane_center(self.ego_lane), cam_z
        self.vehicles: list[Vehicle] = []
        self.next_id = 0
        self._populate()

    # -- sampling -------------------------------------------------------------------
    def _lane_density(self, lane: int) -> float:
        """Vehicles per metre in ``lane``, splitting traffic by ``oncoming_prob``."""
        lay, opt = self.layout, self.options
        n_on = lay.num_oncoming
        if n_on == 0:
            return opt.vehicle_density / 100.0
        if lane < n_on:
            share = opt.oncoming_prob / n_on
        else:
            share = (1 - opt.oncoming_prob) / (lay.num_lanes - n_on)
        return opt.vehicle_density / 100.0 * share * lay.num_lanes

    def _new_vehicle(self, lane: int, z: float) -> Vehicle:
        rng, opt = self.rng, self.options
        kind = int(rng.choice(3, p=[1 - opt.van_prob - opt.truck_prob, opt.van_prob, opt.truck_prob]))
        direction = self.layout.direction(lane)
        if direction > 0:
            desired = self.ego_desired * rng.uniform(0.65, 1.4) * (0.85 if kind == 2 else 1.0)
        else:
            desired = rng.uniform(*ONCOMING_SPEED)
        colour = _PALETTE[rng.integers(len(_PALETTE))] * rng.uniform(0.85, 1.1, 3)
        self.next_id += 1
        return Vehicle(track_id=self.next_id - 1, kind=kind, dims=vehicle_dims(kind, rng),
                       x=self.layout.lane_center(lane), z=z, heading=_heading(direction, 0.0, desired),
                       speed=desired, desired_speed=desired, lane=lane, target_lane=lane,
                       colour=tuple(np.clip(colour, 0.0, 1.0)))

    def _populate(self) -> None:
        """Fill the window with vehicles at random gaps, keeping clear of the ego."""
        z_lo, z_hi = self.window()
        cands = []
        for lane in range(self.layout.num_lanes):
            density = self._lane_density(lane)
            z = z_lo + self.rng.exponential(1.0 / max(density, 1e-6))
            while z < z_hi:
                v = self._new_vehicle(lane, z)
                if lane != self.ego_lane or abs(z - self.cam_z + 1.5) > (v.dims[2] + EGO_LENGTH) / 2 + 3:
                    cands.append(v)
                z += v.dims[2] + 4.0 + self.rng.exponential(1.0 / max(density, 1e-6))
        cands.sort(key=lambda v: abs(v.z - self.cam_z))  # keep the nearest when over the cap
        self.vehicles = cands[: self.options.max_vehicles]
        for _ in range(4):  # start every follower at a speed it can hold behind its leader
            agents = self._agents()
            for i, v in enumerate(self.vehicles):
                v.speed = self._target_speed(i, agents, v.desired_speed)
            self.ego_speed = self._target_speed(len(agents) - 1, agents, self.ego_desired)

    def window(self) -> tuple[float, float]:
        """Road Z range in which vehicles exist."""
        return self.cam_z - BEHIND, self.cam_z + self.options.max_range + AHEAD_MARGIN

    # -- dynamics -------------------------------------------------------------------
    def _agents(self):
        """(lanes, z, length, speed, direction) of every vehicle and, last, the ego."""
        rows = [({v.lane, v.target_lane}, v.z, v.dims[2], v.speed, self.layout.direction(v.lane))
                for v in self.vehicles]
        rows.append(({self.ego_lane}, self.cam_z - 1.5, EGO_LENGTH, self.ego_speed, 1))
        return rows

    def _target_speed(self, me: int, agents, desired: float) -> float:
        """Desired speed, capped by the agent ahead in any lane this agent occupies."""
        lanes, z, length, speed, d = agents[me]
        target = desired
        for j, (o_lanes, oz, o_len, o_speed, _) in enumerate(agents):
            ahead = d * (oz - z)
            if j == me or ahead <= 0 or not (lanes & o_lanes):
                continue
            gap = ahead - (length + o_len) / 2
            if gap < 2.0 * speed + 8.0:
                target = min(target, o_speed if gap > 5.0 else 0.7 * o_speed)
        return target

    def _lane_free(self, lane: int, z: float, length: float, speed: float, agents,
                   clearance: float = 6.0) -> bool:
        """No agent in ``lane`` within ``clearance`` metres plus 3 s of closing speed."""
        return all(lane not in o_lanes
                   or abs(oz - z) > (length + o_len) / 2 + clearance + 3.0 * abs(o_speed - speed)
                   for o_lanes, oz, o_len, o_speed, _ in agents)

    def step(self) -> None:
        """Advance the drive by one frame (``1 / FRAME_RATE`` s)."""
        dt, rng, lay = 1.0 / FRAME_RATE, self.rng, self.layout
        agents = self._agents()
        ego_target = self._target_speed(len(agents) - 1, agents, self.ego_desired)
        for i, v in enumerate(self.vehicles):
            target = self._target_speed(i, agents, v.desired_speed)
            v.speed += float(np.clip(target - v.speed, -6.0 * dt, 2.0 * dt))
            d = lay.direction(v.lane)
            blocked = target < v.desired_speed - 1.0
            rate = self.options.lane_change_rate * (5.0 if blocked else 1.0)
            if v.lane == v.target_lane and rng.random() < rate * dt:
                lane = v.lane + int(rng.choice([-1, 1]))
                if 0 <= lane < lay.num_lanes and lay.direction(lane) == d \
                        and self._lane_free(lane, v.z, v.dims[2], v.speed, agents):
                    v.target_lane = lane
            dx = lay.lane_center(v.target_lane) - v.x
            vx = float(np.clip(dx / dt, -LATERAL_SPEED, LATERAL_SPEED))
            v.x += vx * dt
            if v.target_lane != v.lane and abs(dx) < 1e-6 + LATERAL_SPEED * dt:
                v.x, v.lane = lay.lane_center(v.target_lane), v.target_lane
            v.heading = _heading(d, vx, v.speed)
            v.z += d * v.speed * dt
        self.ego_speed += float(np.clip(ego_target - self.ego_speed, -6.0 * dt, 2.0 * dt))
        self.cam_z += self.ego_speed * dt
        z_lo, z_hi = self.window()
        self.vehicles = [v for v in self.vehicles if z_lo <= v.z <= z_hi]
        self._spawn(z_lo, z_hi)

    def _spawn(self, z_lo: float, z_hi: float) -> None:
        """Maybe add one vehicle at the window's edge where traffic of that lane enters."""
        rng, lay, opt = self.rng, self.layout, self.options
        lane = int(rng.integers(lay.num_lanes))
        lane_target = self._lane_density(lane) * (z_hi - z_lo)
        in_lane = sum(v.lane == lane for v in self.vehicles)
        if rng.random() > 0.4 or len(self.vehicles) >= opt.max_vehicles or in_lane + 1 > lane_target + 0.5:
            return
        v = self._new_vehicle(lane, z_hi)
        if lay.direction(lane) > 0 and v.desired_speed > self.ego_desired:
            v.z = z_lo + 1.0  # faster than the ego: comes from behind and overtakes
        else:
            v.z = z_hi - 1.0
        if self._lane_free(lane, v.z, v.dims[2], v.speed, self._agents(), clearance=10.0):
            self.vehicles.append(v)
