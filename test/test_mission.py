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

"""`modelerr demo mission` end to end: live nodes, replay with /clock, recorded outputs."""

import json

from modelerr_ros.cli import main as cli


def test_mission_demo(tmp_path, capsys):
    out = tmp_path / 'mission'
    rc = cli(['demo', 'mission', '--out', str(out), '--rate', '20'])
    text = capsys.readouterr().out
    assert rc == 0, text
    s = json.loads((out / 'mission_summary.json').read_text())
    # the live nodes ran the shipped configs: the F-16 with its observer
    assert s['model'] == 'f16_longitudinal_observer' and s['observer'] is True
    assert s['false_alarms_before_damage'] == 0
    assert s['intervals_recorded'] == s['samples']        # every sample's interval recorded
    assert s['detection_delay_s'] is not None and s['detection_delay_s'] < 20.0
    # both failures named live, the second found on the damaged model after the first was
    # accepted (rebaseline: auto); the factors within 0.1 of the injected ones
    first, second = s['diagnosis_first'], s['diagnosis_second']
    assert first['isolated'] == ['M_de'] and abs(first['factor']['M_de'] - 0.6) < 0.1, first
    assert s['second_detection_delay_s'] is not None and s['second_detection_delay_s'] < 30.0
    assert second['isolated'] == ['M_q'] and abs(second['factor']['M_q'] - 0.6) < 0.1, second
    assert 'second failure (pitch damping M_q x0.6 at 600 s): found after' in text
    # the deployed (live) estimate is quiet on the healthy flight and finds some loss
    assert s['healthy_alarm_samples']['observer'] == 0
    assert s['smallest_detectable']['observer'] is not None
    assert s['smallest_detectable_loss_estimated'] == s['smallest_detectable']['observer']
    assert (out / 'mission_intervals.png').stat().st_size > 10_000
    assert (out / 'mission_outputs' / 'metadata.yaml').exists()
    assert 'reduction of the smallest detectable failure' in text
    # numbers are numbers in the summary (no '0.6x' strings)
    assert s['reduction_factor'] is None or isinstance(s['reduction_factor'], float)
    assert all(isinstance(r['loss'], float) for r in s['detection_by_loss'])
    assert all(v is None or isinstance(v, float)
               for r in s['detection_by_loss'] for v in r['detection_delay_s'].values())
    # the open-loop columns, offline on the same data: quiet with their calibrated margin
    assert s['healthy_alarm_samples']['open_loop'] == 0
    assert s['healthy_alarm_samples']['open_loop_nominal_valid'] == 0
    assert (out / 'mission_intervals_open_loop.png').stat().st_size > 10_000
