# Copyright 2026 modelerr_ros developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""msg_adapters: field paths on every supported type, bad paths, stamps, encoders (real types)."""

import math

from modelerr_ros.core.errors import EstimateError, UsageError
from modelerr_ros.core.sampler import SamplerSettings
from modelerr_ros.ingest import TopicRouter
from msg_adapters import encode
from msg_adapters.fields import (
    euler_quaternion, FieldPath, import_type, quaternion_euler, Signal, stamp_ns, SUPPORTED,
)
import numpy as np
import pytest

# (type, path, how to set the value on a fresh message)
CASES = [
    ('std_msgs/msg/Float64', 'data', lambda m, v: setattr(m, 'data', v)),
    ('std_msgs/msg/Float32', 'data', lambda m, v: setattr(m, 'data', v)),
    ('std_msgs/msg/Float64MultiArray', 'data[2]', lambda m, v: setattr(m, 'data', [0., 0., v])),
    ('geometry_msgs/msg/Vector3Stamped', 'vector.y', lambda m, v: setattr(m.vector, 'y', v)),
    ('geometry_msgs/msg/TwistStamped', 'twist.angular.y',
     lambda m, v: setattr(m.twist.angular, 'y', v)),
    ('geometry_msgs/msg/PointStamped', 'point.z', lambda m, v: setattr(m.point, 'z', v)),
    ('geometry_msgs/msg/PoseStamped', 'pose.position.x',
     lambda m, v: setattr(m.pose.position, 'x', v)),
    ('geometry_msgs/msg/PoseStamped', 'pose.orientation.pitch',
     lambda m, v: _set_q(m.pose.orientation, 0.0, v, 0.0)),
    ('geometry_msgs/msg/QuaternionStamped', 'quaternion.pitch',
     lambda m, v: _set_q(m.quaternion, 0.1, v, -0.3)),
    ('geometry_msgs/msg/QuaternionStamped', 'quaternion.roll',
     lambda m, v: _set_q(m.quaternion, v, 0.2, 0.4)),
    ('geometry_msgs/msg/QuaternionStamped', 'quaternion.yaw',
     lambda m, v: _set_q(m.quaternion, -0.1, 0.2, v)),
    ('geometry_msgs/msg/QuaternionStamped', 'quaternion.w',
     lambda m, v: setattr(m.quaternion, 'w', v)),
    ('sensor_msgs/msg/Imu', 'angular_velocity.y',
     lambda m, v: setattr(m.angular_velocity, 'y', v)),
    ('sensor_msgs/msg/Imu', 'orientation.pitch', lambda m, v: _set_q(m.orientation, 0, v, 0)),
    ('sensor_msgs/msg/Imu', 'orientation_covariance[4]',
     lambda m, v: m.orientation_covariance.__setitem__(4, v)),
    ('sensor_msgs/msg/JointState', 'position[elevator]',
     lambda m, v: (setattr(m, 'name', ['aileron', 'elevator']),
                   setattr(m, 'position', [9.0, v]))),
    ('sensor_msgs/msg/JointState', 'velocity[1]',
     lambda m, v: setattr(m, 'velocity', [0.0, v])),
]


def _set_q(q, roll, pitch, yaw):
    q.x, q.y, q.z, q.w = euler_quaternion(roll, pitch, yaw)


@pytest.mark.parametrize('tname, path, setter', CASES,
                         ids=[f'{c[0].split("/")[-1]}:{c[1]}' for c in CASES])
def test_extract_and_assign_every_supported_path(tname, path, setter):
    cls = import_type(tname)
    fp = FieldPath.parse(path, cls)
    msg = cls()
    setter(msg, 0.25)
    # float32 fields round to single precision; angles go through sin/asin
    assert fp.extract(msg) == pytest.approx(0.25, rel=1e-7)
    fresh = cls()
    fp.assign(fresh, -0.375)
    assert fp.extract(fresh) == pytest.approx(-0.375, rel=1e-7)


def test_every_supported_type_is_covered():
    assert {c[0] for c in CASES} == set(SUPPORTED)


def test_euler_round_trip_brute_force():
    rng = np.random.default_rng(5)
    from geometry_msgs.msg import Quaternion
    for _ in range(200):
        roll, yaw = rng.uniform(-3, 3, size=2)
        pitch = rng.uniform(-1.5, 1.5)
        q = Quaternion()
        q.x, q.y, q.z, q.w = euler_quaternion(roll, pitch, yaw)
        got = [quaternion_euler(q, w) for w in ('roll', 'pitch', 'yaw')]
        np.testing.assert_allclose(got, [roll, pitch, yaw], rtol=0, atol=1e-9)   # fp rounding


@pytest.mark.parametrize('xyzw', [
    (math.nan, 0.0, 0.0, 1.0), (0.0, math.nan, 0.0, 1.0), (0.0, 0.0, 0.0, math.nan),
    (0.0, math.inf, 0.0, 1.0), (0.0, -math.inf, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0),
    (0.0, 0.5, 0.0, 0.5), (0.0, 1.0, 0.0, 1.0), (0.0, 0.0, 0.0, 1.01),
], ids=['nan_x', 'nan_y', 'nan_w', 'inf_y', 'minus_inf_y', 'zero', 'norm_0.71', 'norm_1.41',
        'norm_1.01'])
@pytest.mark.parametrize('which', ['roll', 'pitch', 'yaw'])
def test_bad_quaternion_gives_nan_not_an_angle(xyzw, which):
    from geometry_msgs.msg import Quaternion
    q = Quaternion()
    q.x, q.y, q.z, q.w = xyzw
    assert math.isnan(quaternion_euler(q, which))


def test_nearly_unit_quaternion_still_gives_its_angle():
    from geometry_msgs.msg import Quaternion
    q = Quaternion()
    x, y, z, w = euler_quaternion(0.0, 0.3, 0.0)
    q.x, q.y, q.z, q.w = x * 1.0005, y * 1.0005, z * 1.0005, w * 1.0005   # float32 round trips
    assert quaternion_euler(q, 'pitch') == pytest.approx(0.3, abs=1e-3)   # norm error 5e-4


@pytest.mark.parametrize('tname, path, match', [
    ('sensor_msgs/msg/Imu', 'angular_velocty.y',
     r"'angular_velocty' does not exist in sensor_msgs/msg/Imu.*header, orientation"),
    ('sensor_msgs/msg/Imu', 'angular_velocity.w',
     r"'w' does not exist in geometry_msgs/msg/Vector3.*x, y, z"),
    ('sensor_msgs/msg/Imu', 'angular_velocity', r'ends at geometry_msgs/Vector3, not a number'),
    ('sensor_msgs/msg/Imu', 'angular_velocity.y.z', r'is a number'),
    ('geometry_msgs/msg/Vector3Stamped', 'vector[0]', r'not a sequence'),
    ('std_msgs/msg/Float64MultiArray', 'data[elevator]', r'indexes by name.*no name list'),
    ('sensor_msgs/msg/JointState', 'name[0]', r'ends at string, not a number'),
    ('geometry_msgs/msg/QuaternionStamped', 'quaternion.pich', r'or roll/pitch/yaw'),
    ('sensor_msgs/msg/Imu', '', r'empty field path'),
    ('sensor_msgs/msg/Imu', 'angular velocity', r'not a field name'),
    ('sensor_msgs/msg/NoSuchType', 'data', r'not installed; supported types'),
    ('Imu', 'data', r'not of the form pkg/msg/Type'),
], ids=['typo', 'nested-typo', 'not-a-number', 'past-a-number', 'index-non-sequence',
        'name-index-without-names', 'string-field', 'euler-typo', 'empty', 'space',
        'unknown-type', 'bad-type-form'])
def test_bad_paths_name_the_type_and_its_fields(tname, path, match):
    with pytest.raises(UsageError, match=match):
        Signal('q', '/imu', tname, path).bind()


def test_absent_name_or_index_in_a_message_is_none_not_an_error():
    cls = import_type('sensor_msgs/msg/JointState')
    fp = FieldPath.parse('position[elevator]', cls)
    msg = cls()
    msg.name = ['rudder']
    msg.position = [1.0]
    assert fp.extract(msg) is None
    assert FieldPath.parse('position[3]', cls).extract(msg) is None


def test_stamps():
    from std_msgs.msg import Float64
    from sensor_msgs.msg import Imu
    m = Imu()
    m.header.stamp.sec, m.header.stamp.nanosec = 1700000000, 123456789
    assert stamp_ns(m) == 1700000000123456789
    assert stamp_ns(Float64()) is None


def _router(model, specs, **kw):
    return TopicRouter(model, specs, SamplerSettings(dt=model.dt, **kw))


F16_SIGNALS = [
    Signal('elevator', '/fcs/surfaces', 'sensor_msgs/msg/JointState', 'position[elevator]',
           180 / math.pi),
    Signal('theta', '/attitude', 'geometry_msgs/msg/QuaternionStamped', 'quaternion.pitch'),
    Signal('q', '/imu', 'sensor_msgs/msg/Imu', 'angular_velocity.y'),
    Signal('alpha', '/imu', 'sensor_msgs/msg/Imu', 'linear_acceleration.z', 0.5),  # shared topic
]


def test_router_shared_topic_and_record_round_trip(f16_flight):
    """Check that record -> messages -> router gives the record back (scales, topic, stamps)."""
    from modelerr_ros.player import record_messages
    model, rec, _ = f16_flight
    router = _router(model, F16_SIGNALS)
    assert sorted(router.topics) == ['/attitude', '/fcs/surfaces', '/imu']
    out = []
    for stamp, topic, msg in record_messages(rec, F16_SIGNALS, start_ns=5 * 10**9):
        assert stamp_ns(msg) == stamp
        out += router.feed(topic, msg)
    assert len(out) == rec.N
    # scale and quaternion round trips: a few ulps
    np.testing.assert_allclose(np.array([s.u for s in out]), rec.u, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(np.array([s.y for s in out]), rec.y, rtol=1e-12, atol=1e-15)


def test_router_unstamped_type_uses_receive_time_and_zero_stamp_is_rejected(small_model):
    specs = [Signal('u1', '/u1', 'std_msgs/msg/Float64', 'data'),
             Signal('u2', '/u2', 'std_msgs/msg/Float64', 'data'),
             Signal('y1', '/y', 'geometry_msgs/msg/PointStamped', 'point.x'),
             Signal('y2', '/y', 'geometry_msgs/msg/PointStamped', 'point.y')]
    router = _router(small_model, specs)
    from std_msgs.msg import Float64
    from geometry_msgs.msg import PointStamped
    out = []
    for k in range(5):
        t = 10**9 + k * 10**8
        out += router.feed('/u1', Float64(data=1.0), receive_ns=t)
        out += router.feed('/u2', Float64(data=2.0), receive_ns=t)
        p = PointStamped()
        p.header.stamp.sec, p.header.stamp.nanosec = divmod(t, 10**9)
        p.point.x, p.point.y = float(k), -float(k)
        out += router.feed('/y', p)
    assert len(out) == 5 and out[3].y[1] == -3.0
    router.feed('/y', PointStamped())
    assert router.sampler.counts['no_stamp'] == 1


@pytest.mark.parametrize('sec, nanosec', [(-1, 0), (-30, 500_000_000), (-(1 << 31), 0),
                                          (1000, 1_000_000_000), (1000, 1_999_999_999)],
                         ids=['minus-1s', 'minus-29.5s', 'int32-min', 'nanosec-1e9',
                              'nanosec-2e9-1'])
def test_router_rejects_a_negative_stamp_like_a_zero_one(small_model, sec, nanosec):
    from geometry_msgs.msg import PointStamped
    specs = [Signal('u1', '/u', 'geometry_msgs/msg/PointStamped', 'point.x'),
             Signal('u2', '/u', 'geometry_msgs/msg/PointStamped', 'point.y'),
             Signal('y1', '/y', 'geometry_msgs/msg/PointStamped', 'point.x'),
             Signal('y2', '/y', 'geometry_msgs/msg/PointStamped', 'point.y')]
    router = _router(small_model, specs)
    collector = router.collector()
    p = PointStamped()
    p.header.stamp.sec, p.header.stamp.nanosec = sec, nanosec
    assert router.feed('/u', p) == []
    collector.feeders['/u'](p)
    # counted, and the sampler never saw it (no signal has a latest stamp)
    assert router.sampler.counts['no_stamp'] == 1 and collector.counts['no_stamp'] == 1
    assert router.sampler.accepted == 0 and collector.stamp == []


@pytest.mark.parametrize('specs_fn, match', [
    (lambda: F16_SIGNALS[:3], r'do not match the model'),
    (lambda: F16_SIGNALS[:3] + [Signal('alpha', '/imu', 'geometry_msgs/msg/Vector3Stamped',
                                       'vector.y')], r"topic '/imu' is configured with two"),
    (lambda: F16_SIGNALS[:3] + [Signal('alpha', '', 'sensor_msgs/msg/Imu', 'x')], r'no topic'),
], ids=['missing-signal', 'two-types-one-topic', 'empty-topic'])
def test_router_configuration_errors(f16_flight, specs_fn, match):
    model = f16_flight[0]
    with pytest.raises(UsageError, match=match):
        _router(model, specs_fn())


def test_encoders_round_trip(f16_flight):
    from modelerr_ros.core.solver import estimate
    model, rec, _ = f16_flight
    est = estimate(model, [rec])
    tol = encode.decode_tolerances(encode.tolerances_msg(est))
    for p in est.parameters:
        assert tol[p.name] == (p.nominal, p.correction, p.tolerance)
    back = encode.decode_estimate(encode.estimate_msg(est))
    np.testing.assert_array_equal(back.tolerances, est.tolerances)
    # a key twice in the topic's JSON: refused as in a file, not the last one winning
    msg = encode.estimate_msg(est)
    msg.data = msg.data.replace('"tolerance":', '"tolerance": 1e9, "tolerance":', 1)
    with pytest.raises(EstimateError, match=r"estimate topic: key 'tolerance' appears twice"):
        encode.decode_estimate(msg)
    mats = encode.model_msgs(est)
    a = mats['A']
    assert a.layout.dim[0].label == 'rows:' + ','.join(model.states)
    np.testing.assert_array_equal(np.reshape(a.data, (model.n, model.n)), est.model.A)
    names = encode.interval_names(model.outputs)
    lo, nom, up, y = (np.arange(3) + k for k in range(4))
    msg = encode.intervals_msg(7 * 10**9 + 5, names, lo, nom, up, y)
    assert stamp_ns(msg) == 7 * 10**9 + 5
    assert msg.name[4] == 'q.lower'
    dec = encode.decode_intervals(msg)
    np.testing.assert_array_equal(dec['upper'], up)
    np.testing.assert_array_equal(dec['measured'], y)
