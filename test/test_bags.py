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

"""Bags (rosbags, MCAP and sqlite3): round trip, bad bags, replay through the live nodes."""

import json
from pathlib import Path
import struct

from modelerr_ros.cli import main as cli
import numpy as np
import pytest
from ros_helpers import CONFIG, domain_id, EST_CFG, Listener, Proc, RMI_CFG, start_node

MODEL = str(CONFIG / 'f16_longitudinal.yaml')
SIGNALS = str(CONFIG / 'signals.yaml')


def tolerances(path):
    return np.array([p['tolerance'] for p in json.loads(Path(path).read_text())['parameters']])


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bag_round_trip_equals_csv(tmp_path, storage, capsys):
    bag, csv = tmp_path / 'flight_bag', tmp_path / 'flight.csv'
    assert cli(['simulate', 'f16', '-o', str(csv), '--bag', str(bag), '--storage', storage,
                '--duration', '120', '--seed', '7']) == 0
    assert cli(['estimate', MODEL, str(bag), '--signals', SIGNALS, '-o',
                str(tmp_path / 'bag.json')]) == 0
    assert cli(['estimate', MODEL, str(csv), '-o', str(tmp_path / 'csv.json')]) == 0
    # the same samples up to the rad<->deg scale and quaternion round trips (a few ulps)
    np.testing.assert_allclose(tolerances(tmp_path / 'bag.json'),
                               tolerances(tmp_path / 'csv.json'), rtol=1e-9, atol=1e-15)
    single = next(bag.glob('*.mcap' if storage == 'mcap' else '*.db3'))
    assert cli(['estimate', MODEL, str(single), '--signals', SIGNALS, '-o',
                str(tmp_path / 'single.json')]) == 0
    np.testing.assert_array_equal(tolerances(tmp_path / 'single.json'),
                                  tolerances(tmp_path / 'bag.json'))
    assert cli(['monitor', MODEL, str(tmp_path / 'bag.json'), str(bag), '--signals', SIGNALS,
                '-o', str(tmp_path / 'iv.csv')]) == 0
    # the flight as a bag and as its CSV is one record (the last bits apart), given twice
    assert cli(['estimate', MODEL, str(bag), str(csv), '--signals', SIGNALS, '-o',
                str(tmp_path / 'twice.json')]) == 2
    assert "'flight' holds the same samples as 'flight_bag'" in capsys.readouterr().err
    assert not (tmp_path / 'twice.json').exists()


def test_bag_info(tmp_path, capsys):
    bag = tmp_path / 'b'
    assert cli(['simulate', 'f16', '--bag', str(bag), '--duration', '10']) == 0
    assert cli(['bag-info', str(bag)]) == 0
    out = capsys.readouterr().out
    assert 'sensor_msgs/msg/Imu' in out and 'duration 10.000 s' in out
    assert 'q          /imu angular_velocity.y -> ok (51 messages)' in out


def _write(path, items, storage='mcap'):
    from modelerr_ros.bag import write_bag
    return write_bag(path, iter(items), storage=storage)


def _flight_messages(duration=30.0, seed=3):
    from modelerr_ros.examples.f16 import simulate
    from modelerr_ros.player import record_messages
    from modelerr_ros.signals import load_params_file, signal_specs
    from modelerr_ros.examples.f16 import f16_model
    model = f16_model()
    rec, _ = simulate(duration=duration, seed=seed, model=model)
    specs = signal_specs(model, load_params_file(SIGNALS))
    return list(record_messages(rec, specs, 10**12)), rec


def _bad_bag(kind, tmp_path):
    msgs, _ = _flight_messages()
    path = tmp_path / kind
    if kind == 'missing-topic':
        _write(path, [m for m in msgs if m[1] != '/imu'])
    elif kind == 'wrong-type':
        from geometry_msgs.msg import Vector3Stamped
        _write(path, [(s, t, Vector3Stamped() if t == '/imu' else m) for s, t, m in msgs])
    elif kind == 'empty':
        from modelerr_ros.bag import write_bag
        write_bag(path, iter([]))
    elif kind == 'backwards':
        imu = [i for i, m in enumerate(msgs) if m[1] == '/imu']
        a, b = imu[40], imu[41]
        # swap the stamps of two consecutive Imu messages (recorded out of order)
        from msg_adapters.fields import set_stamp
        set_stamp(msgs[a][2], msgs[b][0])
        set_stamp(msgs[b][2], msgs[a][0])
        _write(path, msgs)
    elif kind == 'garbage':
        path = tmp_path / 'garbage.mcap'
        path.write_bytes(b'\x89MCAP0\r\n' + bytes(range(256)) * 8)
    elif kind == 'not-a-bag-folder':
        path.mkdir()
    return path


@pytest.mark.parametrize('kind, match', [
    ('missing-topic', r"has no topic '/imu' for signal 'q'; its topics: /air_data"),
    ('wrong-type', r"topic '/imu' is geometry_msgs/msg/Vector3Stamped, the signal 'q' expects "
                   r'sensor_msgs/msg/Imu'),
    ('empty', r'has no topic|no messages'),
    ('backwards', r'stamps go backwards .*--skip-bad-stamps'),
    ('garbage', r'cannot be opened|unreadable'),
    ('not-a-bag-folder', r'no metadata.yaml'),
], ids=['missing-topic', 'wrong-type', 'empty', 'backwards', 'garbage', 'folder'])
def test_bad_bags_give_one_clear_line(tmp_path, capsys, kind, match):
    path = _bad_bag(kind, tmp_path)
    rc = cli(['estimate', MODEL, str(path), '--signals', SIGNALS, '-o',
              str(tmp_path / 'e.json')])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1, err
    assert 'Traceback' not in err
    import re
    assert re.search(match, err), err


def test_backwards_stamps_can_be_skipped_with_a_warning(tmp_path, capsys):
    path = _bad_bag('backwards', tmp_path)
    rc = cli(['estimate', MODEL, str(path), '--signals', SIGNALS, '--skip-bad-stamps', '-o',
              str(tmp_path / 'e.json')])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert 'warning' in err and 'out of order' in err


def test_truncated_bag_yields_what_it_holds_with_a_warning(tmp_path, capsys):
    msgs, rec = _flight_messages(duration=600.0)   # several MCAP chunks
    bag = tmp_path / 'full'
    _write(bag, msgs)
    mcap = next(bag.glob('*.mcap'))
    data = mcap.read_bytes()
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(data[:int(len(data) * 0.6)])
    rc = cli(['estimate', MODEL, str(cut), '--signals', SIGNALS, '-o',
              str(tmp_path / 'e.json')])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert 'truncated or corrupt' in cap.err and 'skipped' in cap.err
    got = json.loads((tmp_path / 'e.json').read_text())['coverage']['samples']
    assert 0 < got < rec.N


@pytest.fixture(scope='module')
def long_bag(tmp_path_factory):
    """Simulate a bag of several MCAP chunks; return it, its .mcap and its chunks."""
    from modelerr_ros.bag import _chunks
    d = tmp_path_factory.mktemp('crc')
    bag = d / 'flight'
    assert cli(['simulate', 'f16', '--bag', str(bag), '--duration', '900', '--seed', '4']) == 0
    mcap = next(bag.glob('*.mcap'))
    chunks = list(_chunks(mcap.read_bytes()))
    assert len(chunks) >= 3
    return bag, mcap, chunks


def test_simulated_bags_carry_chunk_crcs(long_bag):
    import zlib

    from mcap.reader import make_reader
    from modelerr_ros.bag import _reader, check_chunk_crcs
    bag, mcap, chunks = long_bag
    data = mcap.read_bytes()
    for _, _, _, _, comp, at, crc_at in chunks:
        (crc,) = struct.unpack_from('<I', data, crc_at)
        (size,) = struct.unpack_from('<Q', data, at - 8)
        assert comp == '' and crc != 0 and crc == zlib.crc32(data[at:at + size])
    assert check_chunk_crcs(bag) == (len(chunks), 0)
    with open(mcap, 'rb') as fh:        # the mcap library's own check agrees
        n = sum(1 for _ in make_reader(fh, validate_crcs=True).iter_messages())
    reader = _reader(bag)
    try:
        assert n == reader.message_count > 0
    finally:
        reader.close()


@pytest.mark.parametrize('change', ['value', 'deleted', 'no-sums', 'sums-edited',
                                    'topic-sum-removed'])
def test_sqlite3_bag_messages_are_checked_against_the_sums_written_with_it(
        tmp_path, capsys, change):
    """
    Check a SQLite bag's messages (SQLite checks no data) against the sums in its metadata.

    The metadata carries each topic's message count and CRC sum.

    One message's value changed, or one message deleted, is refused naming the topic; a bag
    without the sums (another writer's) is read; unreadable sums are refused.
    """
    import shutil
    import sqlite3

    import yaml

    bag = tmp_path / 'b'
    assert cli(['simulate', 'f16', '--bag', str(bag), '--storage', 'sqlite3', '--duration', '20',
                '--seed', '3']) == 0
    ref = tmp_path / 'ref.json'
    assert cli(['estimate', MODEL, str(bag), '--signals', SIGNALS, '-o', str(ref)]) == 0
    copy = tmp_path / 'c'
    shutil.copytree(bag, copy)
    db = next(copy.glob('*.db3'))
    meta = copy / 'metadata.yaml'
    con = sqlite3.connect(db)
    topic_id, topic = con.execute("select id, name from topics where name = '/imu'").fetchone()
    rid, data = con.execute('select id, data from messages where topic_id = ? limit 1 offset 40',
                            (topic_id,)).fetchone()
    if change == 'value':
        raw = bytearray(data)
        raw[-3] ^= 0x10                  # inside the last float of the message
        con.execute('update messages set data = ? where id = ?', (bytes(raw), rid))
    elif change == 'deleted':
        con.execute('delete from messages where id = ?', (rid,))
    con.commit()
    con.close()
    d = yaml.safe_load(meta.read_text())
    info = d['rosbag2_bagfile_information']
    if change == 'no-sums':
        info['custom_data'] = {}
    elif change == 'sums-edited':
        info['custom_data']['modelerr.messages_crc32'] = '/imu=12:zz'
    elif change == 'topic-sum-removed':      # one topic's sum taken out: it is not checked
        sums = info['custom_data']['modelerr.messages_crc32'].split(',')
        info['custom_data']['modelerr.messages_crc32'] = ','.join(
            x for x in sums if not x.startswith('/imu='))
    if change in ('no-sums', 'sums-edited', 'topic-sum-removed'):
        meta.write_text(yaml.safe_dump(d))
    capsys.readouterr()
    rc = cli(['estimate', MODEL, str(copy), '--signals', SIGNALS, '-o', str(tmp_path / 'e.json')])
    err = capsys.readouterr().err
    if change == 'no-sums':       # nothing to check: the same estimate as from the bag
        assert rc == 0, err
        assert np.array_equal(tolerances(tmp_path / 'e.json'), tolerances(ref))
        return
    assert rc == 2 and len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    if change == 'sums-edited':
        assert 'its message checksums in metadata.yaml are unreadable' in err, err
    elif change == 'topic-sum-removed':
        assert f"bag '{copy}': its checksums name no /imu, whose messages it has" in err, err
    else:
        assert f"bag '{copy}': the messages on {topic} do not match the checksum" in err, err
    assert not (tmp_path / 'e.json').exists()


@pytest.mark.parametrize('command', ['estimate', 'bag-info'])
def test_a_changed_byte_in_the_summary_section_is_refused(tmp_path, capsys, long_bag, command):
    """
    The summary section (channels, schemas, indexes) carries its own CRC-32, checked too.

    A changed byte in a channel record's topic ('/imu' to '+imu') dropped that signal, read
    as a record whose outputs were all missing.
    """
    import shutil

    from mcap.reader import make_reader
    bag, mcap, _ = long_bag
    raw = mcap.read_bytes()
    (crc,) = struct.unpack_from('<I', raw, len(raw) - 8 - 4)
    assert crc != 0                                  # written, and the mcap library agrees:
    with open(mcap, 'rb') as fh:
        assert len(make_reader(fh, validate_crcs=True).get_summary().channels) == 4
    copy = tmp_path / 'flight'
    shutil.copytree(bag, copy)
    at = raw.rfind(b'/imu')                          # the channel record in the summary
    _flip(mcap, copy / mcap.name, at)
    args = {'estimate': ['estimate', MODEL, str(copy), '--signals', SIGNALS, '-o',
                         str(tmp_path / 'e.json')],
            'bag-info': ['bag-info', str(copy)]}[command]
    rc = cli(args)
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and 'Traceback' not in err, err
    assert f'the summary section of {mcap.name}' in err and 'CRC-32' in err, err
    assert not (tmp_path / 'e.json').exists()


def _flip(src, dst, at):
    data = bytearray(src.read_bytes())
    data[at] ^= 0x01
    dst.write_bytes(bytes(data))


@pytest.mark.parametrize('chunk', [0, 1, -1], ids=['first', 'middle', 'last'])
@pytest.mark.parametrize('command', ['estimate', 'monitor', 'bag-info'])
def test_a_changed_byte_in_a_bag_is_refused_naming_the_chunk(tmp_path, capsys, long_bag,
                                                             chunk, command):
    import shutil
    import re
    bag, mcap, chunks = long_bag
    k, off, t0, t1, _, at, _ = chunks[chunk]
    copy = tmp_path / 'flight'
    shutil.copytree(bag, copy)
    _flip(mcap, copy / mcap.name, at + 5000)     # inside a message of that chunk
    args = {'estimate': ['estimate', MODEL, str(copy), '--signals', SIGNALS, '-o',
                         str(tmp_path / 'e.json')],
            'monitor': ['monitor', MODEL, str(tmp_path / 'none.json'), str(copy),
                        '--signals', SIGNALS, '-o', str(tmp_path / 'iv.csv')],
            'bag-info': ['bag-info', str(copy)]}[command]
    if command == 'monitor':
        assert cli(['estimate', MODEL, str(bag), '--signals', SIGNALS, '-o',
                    str(tmp_path / 'none.json')]) == 0
        capsys.readouterr()
    rc = cli(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    want = (rf"bag '{re.escape(str(copy))}': chunk {k} \({mcap.name} byte {off}, messages "
            rf'{t0 * 1e-9:.3f} to {t1 * 1e-9:.3f} s\) does not match its CRC-32')
    assert re.search(want, err), err
    assert not (tmp_path / 'e.json').exists() and not (tmp_path / 'iv.csv').exists()


def test_a_changed_byte_before_a_cut_is_refused_and_a_bag_without_crcs_is_read(
        tmp_path, capsys, long_bag):
    from modelerr_ros.bag import check_chunk_crcs
    bag, mcap, chunks = long_bag
    data = bytearray(mcap.read_bytes())
    cut_at = chunks[2][1] + 100          # cut inside the third chunk
    data[chunks[1][5] + 300] ^= 0x10      # and a changed byte in the second
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(bytes(data[:cut_at]))
    rc = cli(['estimate', MODEL, str(cut), '--signals', SIGNALS, '-o', str(tmp_path / 'e.json')])
    err = capsys.readouterr().err
    assert rc == 2 and 'chunk 1 (cut.mcap byte' in err and 'CRC-32' in err, err
    # a bag written without CRCs (0: none, as MCAP allows) is read, nothing to check
    old = bytearray(mcap.read_bytes())
    for c in chunks:
        struct.pack_into('<I', old, c[6], 0)
    plain = tmp_path / 'old.mcap'
    plain.write_bytes(bytes(old))
    assert check_chunk_crcs(plain) == (0, len(chunks))
    assert cli(['estimate', MODEL, str(plain), '--signals', SIGNALS, '-o',
                str(tmp_path / 'old.json')]) == 0


# ---------------------------------------------------------------------- replay (live nodes)
LEARN_S = 20.0


@pytest.fixture(scope='module')
def replay_bag(tmp_path_factory):
    d = tmp_path_factory.mktemp('replay')
    bag = d / 'flight'
    assert cli(['simulate', 'f16', '--bag', str(bag), '--duration', '30', '--seed', '12']) == 0
    return bag


def _offline_first(bag, seconds):
    """Estimate offline on the first `seconds` of the bag (what learn_then_monitor learns)."""
    from dataclasses import replace
    from modelerr_ros.bag import read_bag
    from modelerr_ros.core.solver import estimate
    from modelerr_ros.examples.f16 import f16_model
    from modelerr_ros.signals import load_params_file, sampler_settings, signal_specs
    model = f16_model()
    params = load_params_file(SIGNALS)
    recs, _ = read_bag(model, bag, signal_specs(model, params), sampler_settings(model, params))
    n = int(round(seconds / model.dt))
    r = recs[0]
    return estimate(model, [replace(r, time=r.time[:n], u=r.u[:n], y=r.y[:n])])


@pytest.mark.parametrize('rate', [1.0, 5.0, 20.0], ids=['rate1', 'rate5', 'rate20'])
def test_replay_through_live_nodes_records_the_offline_estimate(tmp_path, replay_bag, rate):
    from msg_adapters.encode import decode_tolerances
    dom = domain_id(offset=int(rate))
    params = tmp_path / 'p.yaml'
    params.write_text('estimator:\n  ros__parameters:\n    mode: learn_then_monitor\n'
                      f'    learn_duration_s: {LEARN_S}\n    solve_period_s: 1000.0\n'
                      '    use_sim_time: true\n'
                      'rmi_monitor:\n  ros__parameters:\n    use_sim_time: true\n')
    est = start_node('estimator', tmp_path, 'estimator', dom, [*EST_CFG, params])
    rmi = start_node('rmi_monitor', tmp_path, 'rmi', dom, [*RMI_CFG, params])
    out = tmp_path / 'outputs'
    stop = tmp_path / 'stop'
    rec = Proc(['-m', 'modelerr_ros.cli', 'record', str(out), '--stop-file', str(stop),
                '--quiet'], tmp_path / 'record.log', dom)
    lis = Listener(dom)
    try:
        from msg_adapters.fields import stamp_ns
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from modelerr_ros.nodes.common import latched, stream_qos
        lis.subscribe(Float64MultiArray, '/modelerr/tolerances', latched())
        lis.subscribe(JointState, '/modelerr/intervals', stream_qos(5000))
        # the recorder has matched the nodes' publishers (and we the RMI node's intervals)
        lis.wait_for(lambda: 'a publisher matched on each' in rec.log(), 60,
                     "the recorder to match the nodes' publishers")
        lis.wait_for(lambda: lis.node.count_publishers('/modelerr/intervals') >= 1, 30,
                     'the RMI node')
        # the learning part, then (once the RMI node has the final estimate) the rest
        split = LEARN_S + 2.0
        rp = Proc(['-m', 'modelerr_ros.cli', 'replay', str(replay_bag), '--rate', str(rate),
                   '--clock', '--wait', '2', '--quiet', '--end', str(split)],
                  tmp_path / 'replay1.log', dom)
        assert rp.wait(120) == 0, rp.log()
        rp.stop()
        lis.wait_for(lambda: lis.get('/modelerr/tolerances'), 30, 'tolerances')
        lis.wait_for(lambda: 'estimate from topic' in rmi.log(), 30,
                     'the RMI node to take the estimate')
        rp = Proc(['-m', 'modelerr_ros.cli', 'replay', str(replay_bag), '--rate', str(rate),
                   '--clock', '--wait', '2', '--quiet', '--start', str(split)],
                  tmp_path / 'replay2.log', dom)
        assert rp.wait(120) == 0, rp.log()
        rp.stop()
        # the last interval (a few samples before the bag's end) reached us, so it reached
        # the recorder too (same reliable publisher, matched before the replay)
        end_ns = int((30.0 - 1.0) * 1e9)
        lis.wait_for(lambda: any(stamp_ns(m) - stamp_ns(lis.get('/modelerr/intervals')[0])
                                 >= end_ns - int(split * 1e9)
                                 for m in lis.get('/modelerr/intervals')), 30,
                     'the intervals up to the end of the bag')
        n_live = len(lis.get('/modelerr/intervals'))
        stop.write_text('')
        assert rec.wait(30) == 0, rec.log()
    finally:
        lis.close()
        rec.stop()
        est.stop()
        rmi.stop()
    # read the recorded bag: its tolerances equal the offline estimate on the same 20 s
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader
    from std_msgs.msg import Float64MultiArray
    from sensor_msgs.msg import JointState
    with Reader(out) as reader:
        tol = [deserialize_message(bytes(raw), Float64MultiArray)
               for c, t, raw in reader.messages() if c.topic == '/modelerr/tolerances']
        ivs = [deserialize_message(bytes(raw), JointState)
               for c, t, raw in reader.messages() if c.topic == '/modelerr/intervals']
    assert tol, 'no tolerances recorded'
    got = decode_tolerances(tol[-1])
    ref = _offline_first(replay_bag, LEARN_S)
    np.testing.assert_allclose([got[p.name][2] for p in ref.parameters], ref.tolerances,
                               rtol=1e-6, atol=1e-12)
    assert len(ivs) >= n_live > 0   # every interval the nodes published after the estimate
    assert 'Traceback' not in est.log() + rmi.log()
    # the recording carries its chunks' and summary's CRCs, and they hold
    from modelerr_ros.bag import check_chunk_crcs
    checked, unchecked = check_chunk_crcs(out)
    assert checked > 0 and unchecked == 0


def test_bag_metadata_type_hashes_match_what_ros_reports(tmp_path):
    """
    Check that the bag's type hashes equal the ones rclpy announces over DDS.

    `ros2 bag play` checks the RIHS01 hashes in metadata.yaml against the types it loads;
    they must equal the hashes rclpy's own publishers announce over DDS.
    """
    import yaml
    import rclpy
    from msg_adapters.fields import import_type
    bag = tmp_path / 'h'
    assert cli(['simulate', 'f16', '--bag', str(bag), '--duration', '5']) == 0
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9
    topics = {t['topic_metadata']['name']: t['topic_metadata']
              for t in meta['topics_with_message_count']}
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=domain_id())
    node = rclpy.create_node('hash_check', context=ctx)
    try:
        for name, tm in topics.items():
            node.create_publisher(import_type(tm['type']), f'/hash_check{name}', 1)
            info = node.get_publishers_info_by_topic(f'/hash_check{name}')
            assert info, name
            assert str(info[0].topic_type_hash) == tm['type_description_hash'], name
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def test_every_mcap_of_a_split_bag_is_checked(tmp_path, long_bag):
    """A recording split into several .mcap files: each file's chunks are checked."""
    from modelerr_ros.bag import check_chunk_crcs, ChecksumError
    bag, mcap, chunks = long_bag
    split = tmp_path / 'split'
    split.mkdir()
    (split / 'split_0.mcap').write_bytes(mcap.read_bytes())
    _flip(mcap, split / 'split_1.mcap', chunks[1][5] + 64)
    with pytest.raises(ChecksumError, match=r"bag '.*split': chunk 1 \(split_1\.mcap byte"):
        check_chunk_crcs(split)
    (split / 'split_1.mcap').write_bytes(mcap.read_bytes())
    assert check_chunk_crcs(split) == (2 * len(chunks), 0)
