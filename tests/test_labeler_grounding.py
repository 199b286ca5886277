"""Every boundary of the zone, distance and direction tables (SPEC section 2), both sides."""
import math

import numpy as np
import pytest

from labeler import grounding, vocab
from labeler.config import LabelerConfig
from labeler.labelling import label_sequence
from labeler.model import Camera, Frame, Pedestrian

EPS = 1e-9
CFG = LabelerConfig()


@pytest.mark.parametrize("edge, below, above", [
    (0.2, "left", "slightly_left"),
    (0.4, "slightly_left", "front"),
    (0.6, "front", "slightly_right"),
    (0.8, "slightly_right", "right"),
])
def test_zone_boundaries_lower_bound_inclusive(edge, below, above):
    got = grounding.zone_index(np.array([edge - EPS, edge]), CFG.zone_bounds)
    assert [vocab.ZONE_CODES[i] for i in got] == [below, above]


def test_zone_ends_of_the_image():
    got = grounding.zone_index(np.array([0.0, 1.0]), CFG.zone_bounds)
    assert [vocab.ZONE_CODES[i] for i in got] == ["left", "right"]


@pytest.mark.parametrize("edge, below, above", [
    (3.0, "very_close", "close"),
    (6.0, "close", "moderate"),
    (9.0, "moderate", "far"),
    (12.0, "far", "very_far"),
])
def test_distance_boundaries_lower_bound_inclusive(edge, below, above):
    got = grounding.distance_index(np.array([edge - EPS, edge]), CFG.distance_bounds_m)
    assert [vocab.DISTANCE_CODES[i] for i in got] == [below, above]


def _velocity(bearing_deg, speed=1.0):
    """Robot-frame velocity with a compass bearing (clockwise from north = +x; east = -y)."""
    b = math.radians(bearing_deg)
    return np.array([speed * math.cos(b)]), np.array([-speed * math.sin(b)])


SECTORS = ["N", "NE", "E", "SE", "S", "SW", "W", "NW"]


@pytest.mark.parametrize("k", range(8))
def test_direction_sector_boundary_belongs_clockwise(k):
    edge = 22.5 + 45.0 * k
    before = vocab.DIRECTION_CODES[int(grounding.direction_index(*_velocity(edge - 1e-6), 0.2)[0])]
    at = vocab.DIRECTION_CODES[int(grounding.direction_index(*_velocity(edge), 0.2)[0])]
    assert before == SECTORS[k]
    assert at == SECTORS[(k + 1) % 8]


@pytest.mark.parametrize("bearing, code", [(0, "N"), (90, "E"), (180, "S"), (270, "W"), (45, "NE"), (315, "NW")])
def test_direction_sector_centres(bearing, code):
    assert vocab.DIRECTION_CODES[int(grounding.direction_index(*_velocity(bearing), 0.2)[0])] == code


def test_stationary_threshold_lower_bound_inclusive():
    slow = grounding.direction_index(*_velocity(90, 0.2 - EPS), 0.2)[0]
    moving = grounding.direction_index(*_velocity(90, 0.2), 0.2)[0]
    assert vocab.DIRECTION_CODES[slow] == "stationary"
    assert vocab.DIRECTION_CODES[moving] == "E"


def test_pipeline_uses_box_centre_and_camera_centre():
    """A box centred exactly at u = 0.2 W is slightly to the left; distance from the camera centre."""
    cam = Camera.pinhole(width=500, height=400, forward_m=0.5)
    ped = Pedestrian(1, position=(3.5, 0.0), velocity=(0.0, 0.0), bbox=(90.0, 100.0, 110.0, 300.0))
    ped_left = Pedestrian(2, position=(8.0, 1.0), velocity=(0.0, 0.0), bbox=(80.0, 100.0, 119.8, 300.0))
    (lf,) = label_sequence([Frame(0.0, (0.0, 0.0, 0.0), [ped, ped_left], (0.0, 0.0), cam)])
    by_id = {p.track_id: p for p in lf.pedestrians}
    assert by_id[1].zone == "slightly_left" and by_id[2].zone == "left"
    assert by_id[1].distance_m == pytest.approx(3.0) and by_id[1].distance_bin == "close"


def test_robot_yaw_rotates_directions_into_the_robot_frame():
    """World velocity +y seen by a robot facing world +y (yaw 90 deg) is north."""
    cam = Camera.pinhole()
    frame = Frame(0.0, (0.0, 0.0, math.pi / 2), [Pedestrian(1, (0.0, 5.0), (0.0, 1.0))], (0.0, 0.0), cam,
                  project_boxes=True)
    (lf,) = label_sequence([frame])
    assert lf.pedestrians[0].direction == "N" and lf.pedestrians[0].zone == "front"


def test_config_rejects_bad_values_and_round_trips():
    with pytest.raises(ValueError, match="zone_bounds"):
        LabelerConfig(zone_bounds=(0.2, 0.1, 0.6, 0.8))
    with pytest.raises(ValueError, match="unknown labeler setting"):
        LabelerConfig.from_dict({"stationary_sped": 0.3})
    cfg = LabelerConfig(stationary_speed=0.3, distance_bounds_m=(2, 4, 6, 8))
    assert LabelerConfig.from_dict(cfg.to_dict()) == cfg


def test_ground_one_matches_vectorised_rules():
    got = grounding.ground_one((2.9, 0.0), (0.0, -1.0), (118, 0, 138, 10), 640)
    assert got == {"zone": "slightly_left", "distance_bin": "very_close", "direction": "E"}
