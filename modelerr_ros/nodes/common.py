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

"""
What the two nodes share: parameters for the model and the signals, QoS, the subscriptions.

Topic names are relative (``modelerr/...``) so that a namespace or a remap moves them.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
import difflib
import math
import os
from pathlib import Path
import signal
import sys
import threading
import time
from typing import Any, Callable, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from ..core.errors import ModelerrError, UsageError
from ..core.fileio import odd_number
from ..core.initial import START_MODES, warmup_samples
from ..core.model import LinearModel, load_model
from ..core.sampler import OUTPUT_MODES
from ..examples.f16 import f16_model
from ..ingest import TopicRouter
from ..signals import resolve_package_path, sampler_settings, signal_specs

ESTIMATE_TOPIC = 'modelerr/estimate'
TOLERANCES_TOPIC = 'modelerr/tolerances'
MODEL_TOPIC = 'modelerr/model'
INTERVALS_TOPIC = 'modelerr/intervals'
ALARM_TOPIC = 'modelerr/alarm'
#: the diagnoses the RMI node accepted (std_msgs/String JSON, latched): the estimator learns
#: afresh from their onset on, so it learns the damaged aircraft, not a mix
ACCEPTED_TOPIC = 'modelerr/accepted_diagnosis'
DIAGNOSTICS_TOPIC = '/diagnostics'
SAMPLING_MODES = OUTPUT_MODES


def latched() -> QoSProfile:
    """Return a reliable, transient_local, depth-1 QoS: a late subscriber gets the last message."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      history=HistoryPolicy.KEEP_LAST)


def stream_qos(depth: int, reliability: str = 'reliable') -> QoSProfile:
    """Return a volatile, keep-last ``depth`` QoS, reliable or best-effort."""
    rel = {'reliable': ReliabilityPolicy.RELIABLE,
           'best_effort': ReliabilityPolicy.BEST_EFFORT}.get(reliability)
    if rel is None:
        raise UsageError(f'qos_reliability {reliability!r} is unknown: use reliable or '
                         'best_effort')
    return QoSProfile(depth=max(1, int(depth)), reliability=rel,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def state_dir() -> Path:
    """
    Return the user's state directory for the nodes.

    ``$XDG_STATE_HOME/modelerr_ros`` (default ``~/.local/state/modelerr_ros``).
    """
    base = os.environ.get('XDG_STATE_HOME') or os.path.join(os.path.expanduser('~'), '.local',
                                                            'state')
    return Path(base) / 'modelerr_ros'


def default_estimate_file(node: Any = None) -> str:
    """
    Return where the estimator keeps its estimate by default.

    One file per node, from its fully qualified name (namespace and name, as a remap
    ``-r __ns:=``, a launch file's ``namespace`` or ``PushRosNamespace`` set it): a folder per
    namespace level, e.g. ``~/.local/state/modelerr_ros/estimator.json`` for ``/estimator``,
    ``.../modelerr_ros/f16/estimator.json`` for ``/f16/estimator`` and
    ``.../modelerr_ros/fleet/a/estimator.json`` for ``/fleet/a/estimator``. ROS names hold only
    letters, digits, ``_`` and ``/``, so two nodes never share a path (``/a_b`` and ``/a/b``
    included).
    """
    fqn = node.get_fully_qualified_name() if isinstance(node, Node) else '/estimator'
    parts = [p for p in fqn.split('/') if p]
    return str(state_dir().joinpath(*parts[:-1], parts[-1] + '.json'))


def fmt(value: Any) -> str:
    """Format a parameter value as a message shows it (``-1``, ``0.5``, ``'x'``)."""
    if isinstance(value, float):
        return f'{value:g}'
    return repr(value) if isinstance(value, str) else str(value)


@dataclass(frozen=True)
class ParamSpec:
    """
    Describe one declared parameter.

    Its type (from the default), limits and whether it can change while the node runs (the
    others are read-only).
    """

    name: str
    default: Any
    description: str
    runtime: bool = False
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> str | None:
        """Return why ``value`` is not acceptable for this parameter, or None."""
        kind = type(self.default)
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f'{self.name} = {fmt(value)} must be a number'
            value = float(value)
            if not math.isfinite(value):
                return f'{self.name} = {fmt(value)} must be finite'
        elif kind is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return f'{self.name} = {fmt(value)} must be an integer'
        elif kind is bool:
            if not isinstance(value, bool):
                return f'{self.name} = {fmt(value)} must be true or false'
        elif kind is str and not isinstance(value, str):
            return f'{self.name} = {fmt(value)} must be a string'
        if self.lo is not None and value < self.lo:
            return f'{self.name} = {fmt(value)} must be >= {fmt(self.lo)}'
        if self.hi is not None and value > self.hi:
            return f'{self.name} = {fmt(value)} must be <= {fmt(self.hi)}'
        if self.choices and value not in self.choices:
            return (f'{self.name} {value!r} is unknown: use one of '
                    f'{", ".join(self.choices)}')
        return None

    def coerce(self, value: Any) -> Any:
        """Return an integer given for a float parameter as a float."""
        if type(self.default) is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        return value

    def descriptor(self) -> ParameterDescriptor:
        """Build the ROS descriptor: description (with the choices), range, read-only flag."""
        text = self.description
        if self.choices:
            text += f' (one of: {", ".join(self.choices)})'
        if not self.runtime:
            text += ' [read-only: set at startup]'
        desc = ParameterDescriptor(name=self.name, description=text, read_only=not self.runtime)
        if self.choices:
            desc.additional_constraints = f'one of: {", ".join(self.choices)}'
        if self.lo is not None or self.hi is not None:
            if type(self.default) is int:
                desc.integer_range = [IntegerRange(
                    from_value=int(self.lo if self.lo is not None else -2**63),
                    to_value=int(self.hi if self.hi is not None else 2**63 - 1), step=0)]
            else:
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo if self.lo is not None else -sys.float_info.max),
                    to_value=float(self.hi if self.hi is not None else sys.float_info.max),
                    step=0.0)]
        return desc


class Parameters:
    """
    A node's declared parameters, with their specs for the on-set check.

    Every parameter is declared with a descriptor; an integer given for a float parameter
    (``solve_period_s:=5``) is taken as a float, at startup and at run time; a value out of
    range, not among the choices or of the wrong type is a startup :class:`UsageError` naming
    the parameter, and a rejected ``set_parameters`` with the same reason at run time.
    """

    def __init__(self, node: Node) -> None:
        self.node = node
        self.specs: dict[str, ParamSpec] = {}
        # run-time sets refused, by rclpy (type, descriptor range, read-only, undeclared) or by
        # the node's own check
        self.rejected = 0

    def _command_line(self, name: str, spec: 'ParamSpec') -> None:
        """
        Refuse a ``-p name:=value`` of the wrong type or range, whatever else gives the name.

        rcl merges the ``-p`` rules with the params files, and a ``-p`` value of another type
        than a file's (``solve_period_s:=5s`` over a file's 120.0) is dropped there without a
        word: the file's value would run. The rule as typed is checked here instead.
        """
        if name in COMMAND_LINE_PARAMS:
            reason = spec.check(COMMAND_LINE_PARAMS[name])
            if reason:
                raise UsageError(f'{reason} (from -p {name}:=...)')

    def _override(self, name: str) -> Any:
        # rclpy keeps the params-file and -p values meant for this node here (resolved by
        # node name, namespace and /** wildcards)
        ov = getattr(self.node, '_parameter_overrides', {}).get(name)
        return None if ov is None else ov.value

    def declare(self, name: str, default: Any, description: str, *, runtime: bool = False,
                lo: float | None = None, hi: float | None = None,
                choices: tuple[str, ...] = ()) -> Any:
        """Declare a typed parameter and return its value (checked)."""
        from rclpy.exceptions import (InvalidParameterTypeException,
                                      InvalidParameterValueException)

        spec = ParamSpec(name, default, description, runtime, lo, hi, tuple(choices))
        self.specs[name] = spec
        self._command_line(name, spec)
        ov = self._override(name)
        value, ignore = default, False
        if ov is not None:
            reason = spec.check(ov)
            if reason:
                raise UsageError(reason)
            value, ignore = spec.coerce(ov), True
        try:
            got = self.node.declare_parameter(name, value, spec.descriptor(),
                                              ignore_override=ignore).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise UsageError(f'parameter {name}: {exc}') from None
        return got

    def declare_untyped(self, name: str, description: str) -> Any:
        """
        Declare a read-only parameter whose type the params file decides.

        An int or a float scale, empty for the default.
        """
        desc = ParameterDescriptor(name=name, description=description + ' [read-only: set at '
                                   'startup]', dynamic_typing=True, read_only=True)
        got = self.node.declare_parameter(name, None, desc).value
        # a -p value rcl dropped for a params file's of another type ('abc' over 0.017): the
        # rule as typed, for the readers' own checks to refuse
        return COMMAND_LINE_PARAMS.get(name, got)

    def unknown(self) -> list[str]:
        """Return the parameters given to this node (params file, ``-p``) it does not declare."""
        given = getattr(self.node, '_parameter_overrides', {})
        return sorted(n for n in given if not self.node.has_parameter(n))

    def warn_unknown(self) -> list[str]:
        """Log a warning for each unknown parameter, with the closest declared name."""
        names = list(self.node._parameters) if hasattr(self.node, '_parameters') else []
        unknown = self.unknown()
        for n in unknown:
            close = difflib.get_close_matches(n, names, n=1, cutoff=0.7)
            hint = f' (did you mean {close[0]!r}?)' if close else ''
            self.node.get_logger().warning(f'unknown parameter {n!r} ignored: this node has '
                                           f'no such parameter{hint}')
        return unknown

    def pre_set(self, params: list) -> list:
        """Turn integers for float parameters into floats (``add_pre_set_parameters_callback``)."""
        from rclpy.parameter import Parameter

        out = []
        for p in params:
            spec = self.specs.get(p.name)
            if spec is not None and p.type_ == Parameter.Type.INTEGER \
                    and type(spec.default) is float:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            out.append(p)
        return out

    def check(self, params: list) -> tuple[dict[str, Any], str | None]:
        """
        Return the values of the node's parameters in ``params`` and the first reason to reject.

        Read-only ones are rejected by rclpy before this.
        """
        changes: dict[str, Any] = {}
        for p in params:
            spec = self.specs.get(p.name)
            if spec is None:
                continue   # e.g. use_sim_time: rclpy's own
            if not spec.runtime:
                return changes, f'{p.name} is read-only: set it at startup'
            reason = spec.check(p.value)
            if reason:
                return changes, reason
            changes[p.name] = spec.coerce(p.value)
        return changes, None

    def install(self, apply: Callable[[dict[str, Any]], str | None]) -> None:
        """
        Warn about unknown parameters; then check and ``apply`` run-time sets.

        ``apply`` returns a reason to reject, or None once applied.
        """
        from rcl_interfaces.msg import SetParametersResult

        self.warn_unknown()

        def on_set(params: list) -> SetParametersResult:
            changes, reason = self.check(params)
            if reason is None and changes:
                try:
                    reason = apply(changes)
                except Exception as exc:  # noqa: BLE001 - a bad set must not end the node
                    reason = f'not applied: {type(exc).__name__}: {exc}'
            if reason:
                # counted and logged with rclpy's own refusals, by the set's wrapper below
                return SetParametersResult(successful=False, reason=reason)
            if changes:
                self.node.get_logger().info('parameters changed: ' + ', '.join(
                    f'{k} = {fmt(v)}' for k, v in changes.items()))
            return SetParametersResult(successful=True)

        self.node.add_pre_set_parameters_callback(self.pre_set)
        self.node.add_on_set_parameters_callback(on_set)
        self._count_refusals()

    def _count_refusals(self) -> None:
        """
        Count and log every refused set, wherever it was refused.

        rclpy refuses some sets before the node's on-set callback sees them: a value of another
        type than the parameter's, one outside a descriptor's range, a read-only parameter, an
        undeclared name (``ParameterNotDeclaredException``). The parameter services
        (``~/set_parameters``, ``~/set_parameters_atomically``) and in-process sets all go
        through the node's public ``set_parameters`` and ``set_parameters_atomically``: wrapped
        here (on this node object only), each refused result counts once in
        :attr:`rejected` and is logged with its reason.
        """
        from rclpy.exceptions import ParameterNotDeclaredException

        node = self.node

        def refused(reason: str) -> None:
            self.rejected += 1
            node.get_logger().warning(f'parameter set rejected: {reason}')

        def atomically(orig: Callable[[list], Any]) -> Callable[[list], Any]:
            def wrapped(parameter_list: list) -> Any:
                try:
                    result = orig(parameter_list)
                except ParameterNotDeclaredException:
                    names = [p.name for p in parameter_list if not node.has_parameter(p.name)]
                    refused(f'{", ".join(names) or "a parameter"}: this node has no such '
                            'parameter')
                    raise
                if not result.successful:
                    refused(result.reason or 'refused')
                return result
            return wrapped

        one_by_one = atomically(node.set_parameters_atomically)
        node.set_parameters_atomically = one_by_one

        def set_parameters(parameter_list: list) -> list:
            # as rclpy's: one atomic set per parameter, in order
            return [one_by_one([p]) for p in parameter_list]

        node.set_parameters = set_parameters


def replace_config(cfg: Any, changes: dict[str, Any]) -> Any:
    """
    Return ``cfg`` with the changed parameters, by field name.

    ``cfg`` is a frozen config dataclass with an ``inputs`` :class:`InputConfig`.
    """
    own = {f.name for f in fields(cfg)}
    mine = {k: v for k, v in changes.items() if k in own}
    shared = {k: v for k, v in changes.items() if k not in own}
    if shared:
        mine['inputs'] = replace(cfg.inputs, **shared)
    return replace(cfg, **mine)


def default_model() -> LinearModel:
    """Return the F-16 reference model shipped with the package."""
    return f16_model()


def load_node_model(path: str) -> LinearModel:
    """
    Load the model file, or the built-in open-loop F-16 model when ``path`` is empty.

    ``package://modelerr_ros/config/<name>`` names a model file the package ships, found
    wherever it is installed (source tree, wheel, colcon install space).
    """
    return default_model() if not path else load_model(resolve_package_path(path))


def declare_signals(params: Parameters, model: LinearModel) -> dict[str, Any]:
    """
    Declare ``signals.<name>.*`` for every model input and output and ``sampling.*``.

    All are read-only; return them flattened.
    """
    out: dict[str, Any] = {}
    for name in list(model.inputs) + list(model.outputs):
        kind = 'input' if name in model.inputs else 'output'
        for key, desc in (('topic', f'topic carrying model {kind} {name!r}'),
                          ('type', 'message type of that topic, e.g. sensor_msgs/msg/Imu'),
                          ('field', f'field path to {name!r} in that message, e.g. '
                                    'angular_velocity.y, position[elevator], '
                                    'quaternion.pitch')):
            out[f'signals.{name}.{key}'] = params.declare(f'signals.{name}.{key}', '', desc)
        out[f'signals.{name}.scale'] = params.declare_untyped(
            f'signals.{name}.scale', f'factor from the field to the model units of {name!r} '
            '(default 1)')
    out['sampling.tolerance_s'] = params.declare_untyped(
        'sampling.tolerance_s', 'largest distance (s) between an output message and the '
        'grid instant it is used for (default dt/2)')
    out['sampling.mode'] = params.declare('sampling.mode', 'nearest', 'output sampling',
                                          choices=SAMPLING_MODES)
    out['sampling.max_gap_s'] = params.declare_untyped(
        'sampling.max_gap_s', 'longest input hold and longest wait for a stalled signal '
        '(s); a longer gap ends the record (default 5 dt)')
    out['sampling.wait_s'] = params.declare_untyped(
        'sampling.wait_s', 'longest wait (s of stamp time) for a signal lagging behind '
        'the others before its value counts as missing (default max(2 s, max_gap))')
    return out


@dataclass(frozen=True)
class InputConfig:
    """Parameters both nodes share: how they subscribe, report and start records."""

    diagnostics_period_s: float
    qos_depth: int
    qos_reliability: str
    record_start: str
    warmup_s: float
    gap_start: str = 'estimate'

    def qos(self) -> QoSProfile:
        """Return the QoS of the signal subscriptions."""
        return stream_qos(self.qos_depth, self.qos_reliability)

    def warmup(self, model: LinearModel) -> int:
        """Return the warm-up length in samples (0 when records start from the model's x0)."""
        return warmup_samples(model.dt, self.warmup_s) if self.record_start == 'estimate' else 0

    def starts_mid_flight(self, sample: Any, fresh: bool) -> bool:
        """
        Return whether the record ``sample`` starts is monitored as started mid-flight.

        Such a record's state is fitted to a warm-up (open loop) or its predictor starts from
        ``x0`` away from it (observer): its intervals use the estimate's restart margin.
        """
        if fresh and sample.record == 0 and sample.index == 0:
            return self.record_start == 'estimate'
        return not (self.record_start == 'model' and self.gap_start == 'model')

    def record_warmup(self, model: LinearModel, sample: Any, fresh: bool) -> int:
        """
        Return the warm-up (samples) of the record ``sample`` starts.

        Only the very first record, from its first grid instant, on a node that has not been
        reset (``fresh``), starts as ``record_start`` says. Every later record (after a gap in
        an input, dropped messages, a time reset, a ``~/reset`` in mid-record) starts
        mid-flight: its initial state is fitted to ``warmup_s`` of outputs (open loop), or the
        observer's predictor converges from ``x0`` over its settling samples, which give no
        rows and no alarm test. So no drop or restart can make the LP infeasible.
        """
        if not self.starts_mid_flight(sample, fresh):
            return 0    # from x0: trim (with gap_start: model, the CLI's records)
        if fresh and sample.record == 0 and sample.index == 0:
            return self.warmup(model)
        if model.observer is not None:
            return 0
        return warmup_samples(model.dt, self.warmup_s if self.warmup_s > 0 else 20.0)


def read_input_config(params: Parameters, warmup_note: str) -> InputConfig:
    """
    Declare and check the shared parameters.

    ``warmup_note`` says what the warm-up samples do in this node. Only
    ``diagnostics_period_s`` can change at run time.
    """
    d = params.declare
    cfg = InputConfig(
        diagnostics_period_s=d('diagnostics_period_s', 1.0, 'seconds between status messages '
                               'on /diagnostics', runtime=True, lo=0.01, hi=3600.0),
        qos_depth=d('qos_depth', 1000, 'subscription queue depth', lo=1, hi=10_000_000),
        qos_reliability=d('qos_reliability', 'reliable', 'QoS reliability of the signal '
                          'subscriptions', choices=('reliable', 'best_effort')),
        record_start=d('record_start', 'model', 'initial state of a new record: model (the '
                       "model's x0, e.g. trim at takeoff) or estimate (fitted to the first "
                       'warmup_s of outputs, for a start mid-flight)',
                       choices=tuple(START_MODES)),
        warmup_s=d('warmup_s', 20.0, 'seconds of data used to fit the initial state when '
                   f'record_start is estimate ({warmup_note})', lo=0.0, hi=86400.0),
        gap_start=d('gap_start', 'estimate', 'initial state of a record that starts after a '
                    'gap in an input, dropped messages, a time reset or ~/reset: estimate '
                    '(mid-flight: fitted to its first warmup_s of outputs; with an observer, '
                    "the predictor's settling samples are masked) or model (x0: only when "
                    'every such record is a new flight from trim)', choices=tuple(START_MODES)),
    )
    if cfg.record_start == 'estimate' and not cfg.warmup_s > 0:
        raise UsageError(f'warmup_s = {cfg.warmup_s} must be > 0 when record_start is '
                         'estimate')
    return cfg


SAMPLE_LEVEL = ('record_reset', 'time_reset', 'output_missing')


def sampler_status(sampler: Any, router: Any = None, params: Any = None) -> dict[str, Any]:
    """
    Return the sampler's counts for /diagnostics.

    ``rejected_<reason>`` for rejected messages, the sample-level events under their own
    names; ``messages_received`` and ``messages_dropped`` on the signal subscriptions (the gaps
    in the publishers' sequence numbers: e.g. a queue overflow; per topic when any;
    ``unknown`` when the middleware gives no sequence numbers), ``messages_lost`` (the
    middleware's message-lost event, per topic when any), ``topics_wrong_type`` (signal topics
    with a publisher of another type: ``topic=type|type,...``, when any) and
    ``parameter_sets_rejected``; ``signal_publishers``: the fewest publishers any signal
    subscription has matched on the node's side.
    """
    vals: dict[str, Any] = {'messages_accepted': sampler.accepted,
                            'last_sample_ns': sampler.last_instant or 0}
    for reason, v in sampler.counts.items():
        vals[reason if reason in SAMPLE_LEVEL else f'rejected_{reason}'] = v
    if router is not None:
        drops = getattr(router, 'drops', None)
        if drops is not None:
            vals['messages_received'] = drops.received
            vals['messages_dropped'] = drops.dropped if drops.numbered() else 'unknown'
            if drops.dropped:
                vals['messages_dropped_by_topic'] = ','.join(
                    f'{t}={g.dropped}' for t, g in drops.topics.items() if g.dropped)
        lost = getattr(router, 'lost', {})
        vals['messages_lost'] = sum(lost.values())
        if any(lost.values()):
            vals['messages_lost_by_topic'] = ','.join(f'{t}={n}' for t, n in lost.items() if n)
        wrong = wrong_types_text(router)
        if wrong:
            vals['topics_wrong_type'] = wrong
        vals.update(topic_warnings(router)[0])
        subs = getattr(router, 'subscriptions', None)
        if subs:   # the fewest publishers any signal subscription has matched (0: not yet)
            vals['signal_publishers'] = min(sub.get_publisher_count() for sub in subs)
    if params is not None:
        vals['parameter_sets_rejected'] = params.rejected
    return vals


def model_and_router(params: Parameters, model_file: str) -> tuple[LinearModel, TopicRouter]:
    """Load the model, declare its signal parameters and build the router."""
    model = load_node_model(model_file)
    return model, make_router(model, declare_signals(params, model))


def make_router(model: LinearModel, params: dict[str, Any]) -> TopicRouter:
    """Build signals and sampler from declared parameters (UsageError names what is wrong)."""
    return TopicRouter(model, signal_specs(model, params), sampler_settings(model, params))


def subscribe_signals(node: Node, router: TopicRouter, qos: QoSProfile,
                      handler: Callable[[str, Any], None], group=None,
                      quiet_s: float = 1.0, long_s: float = 30.0) -> list:
    """
    Subscribe to every configured topic once; ``handler(topic, msg)``.

    An unexpected error in the handler is logged (throttled) and counted in
    ``router.sampler.counts['internal_error']``; it never ends the node. Losses are counted two
    ways, per topic:

    * ``router.drops`` (:class:`~modelerr_ros.drops.SequenceGaps`): messages received, and
      messages dropped before the node took them, from the gaps in each publisher's sequence
      numbers (the message info of the callback). A keep-last queue that overflowed because the
      node fell behind shows only here: Fast DDS does not report it as lost. Logged as one
      warning line per burst (once no drop has come for ``quiet_s`` of steady time; every
      ``long_s`` while drops go on), with the count per topic, not one line per message.
    * ``router.lost``: what the middleware reports through the message-lost event (e.g. a
      best-effort sample lost on the way); such a message can show as a gap too.
    """
    from rclpy.clock import Clock, ClockType
    from rclpy.event_handler import SubscriptionEventCallbacks

    from ..drops import SequenceGaps

    router.lost = dict.fromkeys(router.types, 0)
    router.drops = SequenceGaps(router.types)
    bursts = _DropBursts(node, router.drops, quiet_s, long_s)
    safe = _guarded_handler(node, router, handler, bursts)
    from rclpy.exceptions import InvalidTopicNameException

    subs = []
    for topic, cls in router.types.items():
        events = SubscriptionEventCallbacks(
            message_lost=lambda info, t=topic: _count_lost(node, router, t, info))
        try:
            subs.append(node.create_subscription(cls, topic, _with_info(safe, topic), qos,
                                                 callback_group=group, event_callbacks=events))
        except InvalidTopicNameException:
            names = [b.spec.name for b in router.bound if b.spec.topic == topic]
            raise UsageError(f'signals.{names[0] if names else "?"}.topic = {topic!r} is not a '
                             'valid ROS topic name (letters, digits, _ and / only, no space, '
                             'not starting with a digit)') from None
    # a burst is logged once it is over, on steady time (sim time may stand still)
    node.create_timer(min(quiet_s, long_s) / 4, bursts.log, callback_group=group,
                      clock=Clock(clock_type=ClockType.STEADY_TIME))
    watch_topic_types(node, router, group)
    router.subscriptions = subs
    return subs


def _count_lost(node: Node, router: TopicRouter, topic: str, info: Any) -> None:
    """Count the messages the middleware reports lost on ``topic`` and warn (throttled)."""
    n = int(getattr(info, 'total_count_change', 0) or 0)
    router.lost[topic] += n
    node.get_logger().warning(f'{n} message(s) on {topic} lost before this node got them '
                              f'({router.lost[topic]} in all; see /diagnostics)',
                              throttle_duration_sec=5.0)


class _DropBursts:
    """
    Log the messages dropped before the node took them, one warning line per burst.

    A burst is over once no drop has come for ``quiet_s`` of steady time; while drops go on,
    a line is logged every ``long_s``.
    """

    def __init__(self, node: Node, drops: Any, quiet_s: float, long_s: float) -> None:
        self.node = node
        self.drops = drops
        self.quiet_s = quiet_s
        self.long_s = long_s
        self.start = 0.0
        self.last = 0.0
        self.on = False

    def dropped(self) -> None:
        """Note a drop now: it starts a burst or extends the one under way."""
        now = time.monotonic()
        if not self.on:
            self.on, self.start = True, now
        self.last = now

    def log(self) -> None:
        """Log the burst under way once it is over (or has gone on for ``long_s``)."""
        now = time.monotonic()
        if not self.on or (now - self.last < self.quiet_s
                           and now - self.start < self.long_s):
            return
        pending = self.drops.take_pending()
        seconds = self.last - self.start
        self.on, self.start = False, now
        if pending:
            logger(self.node).warning(
                'messages dropped before this node took them: '
                + ', '.join(f'{n} on {t}' for t, n in pending.items())
                + f' within {seconds:.1f} s ({self.drops.dropped} in all; the queue overflowed '
                'because the node fell behind the publishers, or the link lost them: raise '
                'qos_depth if this recurs; see /diagnostics)')


def _guarded_handler(node: Node, router: TopicRouter, handler: Callable[[str, Any], None],
                     bursts: _DropBursts) -> Callable[[str, Any, Any], None]:
    """
    Return ``safe(topic, msg, info)``: count the message's drops, then ``handler(topic, msg)``.

    An error in the handler is logged (throttled) and counted as ``internal_error``; during a
    stop (the context is gone) it is passed over.
    """
    def safe(topic: str, msg: Any, info: Any) -> None:
        if bursts.drops.seen(topic, info):
            bursts.dropped()
        try:
            handler(topic, msg)
        except Exception as exc:  # noqa: BLE001 - keep the node and its data alive
            if not node.context.ok():
                return   # stopping (Ctrl-C): the publishers' context is gone
            router.sampler.reject('internal_error')
            node.get_logger().error(f'message on {topic} not processed: '
                                    f'{type(exc).__name__}: {exc}', throttle_duration_sec=5.0)

    return safe


def _with_info(safe: Callable[[str, Any, Any], None], topic: str) -> Callable[[Any, Any], None]:
    """Return the subscription callback of ``topic`` for ``safe``."""
    # two arguments: rclpy passes the message info (with the sequence number)
    return lambda msg, info: safe(topic, msg, info)


#: seconds of steady time between two checks of the signal topics (graph and stamps)
TYPE_CHECK_PERIOD_S = 1.0
#: seconds of steady time /diagnostics keeps a WARN after the last conflicting message
CONFLICT_WARN_S = 10.0


def type_name(cls: type) -> str:
    """Return the ROS name of a message class, e.g. ``'std_msgs/msg/Float64'``."""
    return f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}'


def silent_topics(router: TopicRouter, arriving: set[str] = frozenset()) -> dict[str, float]:
    """
    Return the signal topics that stopped while others go on, with how long (s of stamp time).

    A topic is silent when the newest stamp of any signal is more than the sampler's ``wait``
    (default ``max(2 s, max_gap)``) past the latest stamp on that topic (or past the first
    stamp of all, for a topic that never delivered). Past that the sampler no longer waits for
    it: an input's held value is older than ``max_gap``, so the record ends and no sample is
    formed until the input is back; an output is missing in every sample. Stamp time, so a
    replay at any rate says the same; when every topic stops, none is silent (nothing is
    sampled at all). A topic in ``arriving`` (messages came since the last check) is not
    silent: in a burst the node takes one topic's queue after another, so a topic can lag the
    others by many seconds of stamps while its messages are still coming.
    """
    sampler = router.sampler
    latest = sampler.latest_stamps()
    seen = [t for t in latest if t is not None]
    if not seen or sampler.first_stamp is None:
        return {}
    newest = max(seen)
    out: dict[str, float] = {}
    for topic, sigs in router.topics.items():
        stamps = [latest[idx] for idx, _ in sigs if latest[idx] is not None]
        last = max(stamps) if stamps else sampler.first_stamp
        if newest - last > sampler.wait_ns and topic not in arriving:
            out[topic] = (newest - last) * 1e-9
    return out


def watch_topic_types(node: Node, router: TopicRouter, group=None,
                      period_s: float = TYPE_CHECK_PERIOD_S) -> None:
    """
    Check every signal topic every ``period_s`` of steady time: its publishers and its stamps.

    * **Wrong type.** A publisher of another type never matches the node's subscription, so
      its messages never arrive and the signals on that topic are never fed; the middleware
      says nothing. The graph does: ``router.wrong_types`` maps each such topic to the other
      types published on it (``topics_wrong_type`` on /diagnostics, WARN).
    * **Several publishers.** A signal has one source: with two, the sampler takes whichever
      message comes first for each stamp (a later one with the same stamp is a duplicate) and
      interleaves their messages when their stamps differ, so the samples mix two sources
      without a word. ``router.publishers`` maps each topic with more than one publisher of its
      type to their nodes (``topics_multiple_publishers``, WARN), even while they agree: the
      node cannot tell which one is right.
    * **Conflicting messages.** A message repeating a stamp already taken for its signal with
      another value (``router.sampler.conflicts``; ``stamp_conflicts`` on /diagnostics, WARN
      for ``CONFLICT_WARN_S`` after the last one). This catches what the graph cannot see: two
      sources merged behind one publisher (a relay, a bridge, a replay into a live system).
    * **Silent topic.** A topic whose stamps stopped while the others go on
      (:func:`silent_topics`; ``topics_silent``, WARN, naming the topic).

    Each is logged once when it appears (and once when it is gone), not once per check.
    """
    from rclpy.clock import Clock, ClockType

    watch = _TopicWatch(node, router)
    node.create_timer(period_s, watch.check, callback_group=group,
                      clock=Clock(clock_type=ClockType.STEADY_TIME))


class _TopicWatch:
    """
    Keep the state of :func:`watch_topic_types` between its checks.

    Sets ``router.wrong_types``, ``router.publishers``, ``router.silent`` and
    ``router.conflict_at`` (steady time of the last new conflicting message).
    """

    def __init__(self, node: Node, router: TopicRouter) -> None:
        self.node = node
        self.router = router
        router.wrong_types = {}
        router.publishers = {}
        router.silent = {}
        router.conflict_at = None    # steady time of the last new conflicting message
        self.expected = {t: type_name(cls) for t, cls in router.types.items()}
        self.signal_names = {t: [b.spec.name for _, b in sigs]
                             for t, sigs in router.topics.items()}
        self.received: dict[str, int] = {}   # messages received per topic at the last check
        self.conflicts_seen = 0              # the count of conflicts seen
        self.conflicts_logged = -math.inf    # when they were last logged (steady s)

    def check(self) -> None:
        """Check every signal topic's graph, the conflicting messages and the silent topics."""
        if not self.node.context.ok():
            return
        for topic, want in self.expected.items():
            self.check_graph(topic, want)
        self.check_conflicts()
        self.check_silent()

    def check_graph(self, topic: str, want: str) -> None:
        """Check the types and the number of the publishers on ``topic`` (of type ``want``)."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - a graph query must never end the node
            return
        sigs = ', '.join(self.signal_names.get(topic, []))
        self._check_types(topic, want, sigs, infos)
        self._check_writers(topic, want, sigs, infos)

    def _check_types(self, topic: str, want: str, sigs: str, infos: list) -> None:
        """Note and log a publisher of another type than ``want`` on ``topic`` (or its end)."""
        router = self.router
        others = sorted({i.topic_type for i in infos if i.topic_type != want})
        before = router.wrong_types.get(topic)
        if others and others != before:
            router.wrong_types[topic] = others
            logger(self.node).warning(
                f'{topic}: published as {", ".join(others)}, but the signal(s) {sigs} expect '
                f'{want}: those messages never reach this node ({sigs} not fed); fix the '
                "publisher or the signal's type in the signals configuration (see "
                '/diagnostics topics_wrong_type)')
        elif not others and before:
            del router.wrong_types[topic]
            logger(self.node).info(f'{topic}: no publisher of another type than {want} any more')

    def _check_writers(self, topic: str, want: str, sigs: str, infos: list) -> None:
        """Note and log several publishers of type ``want`` on ``topic`` (or their end)."""
        router = self.router
        writers = sorted(f'{i.node_namespace.rstrip("/")}/{i.node_name}' for i in infos
                         if i.topic_type == want)
        before = router.publishers.get(topic)
        if len(writers) > 1 and writers != before:
            router.publishers[topic] = writers
            logger(self.node).warning(
                f'{topic}: {len(writers)} publishers ({", ".join(writers)}) for the signal(s) '
                f'{sigs}: their messages are mixed into one signal (for a stamp both send, the '
                'first to arrive is taken); keep one source per signal topic (see /diagnostics '
                'topics_multiple_publishers, stamp_conflicts)')
        elif len(writers) <= 1 and before:
            del router.publishers[topic]
            logger(self.node).info(f'{topic}: one publisher again')

    def check_conflicts(self) -> None:
        """Note new conflicting messages and log them (one line per ``CONFLICT_WARN_S``)."""
        router = self.router
        total = sum(router.sampler.conflicts)
        if total <= self.conflicts_seen:
            return
        self.conflicts_seen = total
        now = time.monotonic()
        router.conflict_at = now
        if now - self.conflicts_logged >= CONFLICT_WARN_S:   # one line per 10 s at most
            self.conflicts_logged = now
            logger(self.node).warning(
                f'{conflicts_text(router)}: message(s) repeating a stamp already taken with '
                'another value: two sources disagree about the same instant (the first '
                'value was kept); keep one source per signal topic (see /diagnostics '
                'stamp_conflicts)')

    def check_silent(self) -> None:
        """Note the silent topics (:func:`silent_topics`); log each that falls or comes back."""
        router = self.router
        drops = getattr(router, 'drops', None)
        counts = ({t: g.received for t, g in drops.topics.items()} if drops is not None
                  else {})
        arriving = {t for t, n in counts.items() if n != self.received.get(t)}
        self.received = counts
        now = silent_topics(router, arriving)
        for topic, secs in now.items():
            if topic not in router.silent:
                sigs = ', '.join(self.signal_names.get(topic, []))
                logger(self.node).warning(
                    f'{topic}: no message for {secs:.1f} s of stamp time while the other signal '
                    f'topics go on: {sigs} stopped (an input held longer than max_gap ends the '
                    'record and no sample is formed until it is back; an output is missing in '
                    'every sample); see /diagnostics topics_silent')
        for topic in router.silent:
            if topic not in now:
                logger(self.node).info(f'{topic}: messages again')
        router.silent = now


def conflicts_text(router: Any) -> str:
    """Return the conflicting messages per topic, ``topic=n,...`` ('' when none)."""
    conflicts = router.sampler.conflicts
    per: dict[str, int] = {}
    for topic, sigs in router.topics.items():
        n = sum(conflicts[idx] for idx, _ in sigs)
        if n:
            per[topic] = n
    return ','.join(f'{t}={n}' for t, n in per.items())


def wrong_types_text(router: Any) -> str:
    """Return the /diagnostics form of ``router.wrong_types`` ('' when there is none)."""
    wrong = getattr(router, 'wrong_types', None) or {}
    return ','.join(f'{t}={"|".join(v)}' for t, v in sorted(wrong.items()))


def topic_warnings(router: Any) -> tuple[dict[str, Any], list[str]]:
    """
    Return the signal topics' /diagnostics values and the WARN texts (none: no WARN).

    Wrong publisher types, several publishers, conflicting messages (recent), silent topics.
    """
    vals: dict[str, Any] = {}
    texts: list[str] = []
    wrong = wrong_types_text(router)
    if wrong:
        texts.append(f'a signal topic has a publisher of the wrong type ({wrong})')
    pubs = getattr(router, 'publishers', None) or {}
    if pubs:
        vals['topics_multiple_publishers'] = ','.join(
            f'{t}={"|".join(w)}' for t, w in sorted(pubs.items()))
        texts.append('several publishers on ' + ', '.join(sorted(pubs)) + ' (mixed into one '
                     'signal)')
    vals['stamp_conflicts'] = sum(router.sampler.conflicts)
    conflicts = conflicts_text(router)
    if conflicts:
        vals['stamp_conflicts_by_topic'] = conflicts
        at = getattr(router, 'conflict_at', None)
        if at is not None and time.monotonic() - at < CONFLICT_WARN_S:
            texts.append(f'messages disagreeing about the same stamp ({conflicts})')
    silent = getattr(router, 'silent', None) or {}
    if silent:
        vals['topics_silent'] = ','.join(f'{t}={s:.1f}s' for t, s in sorted(silent.items()))
        texts.append('no message on ' + ', '.join(
            f'{t} for {s:.1f} s' for t, s in sorted(silent.items())) + ' while the others go on')
    return vals, texts


def logger(node: Node) -> Any:
    """
    Return the node's logger.

    Once the context is down (Ctrl-C) a console-only logger, since the node's /rosout
    publisher can no longer publish (rcl would print an error for each line).
    """
    if node.context.ok():
        return node.get_logger()
    from rclpy.logging import get_logger

    return get_logger(f'{node.get_name()}.stopping')


def status_name(node: Node, what: str) -> str:
    """
    Return the name of the node's /diagnostics status.

    ``estimator: ...`` at the root namespace, ``f16/estimator: ...`` under ``/f16``, so
    vehicles sharing /diagnostics stay apart.
    """
    return f'{node.get_fully_qualified_name().lstrip("/")}: {what}'


class SpecCollector:
    """
    Stand in for :class:`Parameters` to list a node's parameters without ROS (``--help``).

    Every ``declare`` records its spec and returns the default.
    """

    def __init__(self) -> None:
        self.specs: list[ParamSpec] = []

    def declare(self, name: str, default: Any, description: str, *, runtime: bool = False,
                lo: float | None = None, hi: float | None = None,
                choices: tuple[str, ...] = ()) -> Any:
        self.specs.append(ParamSpec(name, default, description, runtime, lo, hi,
                                    tuple(choices)))
        return default

    def declare_untyped(self, name: str, description: str) -> Any:
        self.specs.append(ParamSpec(name, None, description))
        return None


def usage(executable: str, doc: str, read_config: Callable[[Any], Any]) -> str:
    """
    Return the ``--help`` text.

    What the node does, how to start it, every parameter with its default and description
    (signals for the shipped F-16 model).
    """
    col = SpecCollector()
    read_config(col)
    declare_signals(col, default_model())
    lines = [f'usage: {executable} [--help] [--ros-args --params-file FILE ... -p NAME:=VALUE '
             '...]', '', doc.strip().splitlines()[0], '',
             'parameters (default; [runtime]: can be set while the node runs):']
    for sp in col.specs:
        default = ('(by the params file)' if sp.default is None else
                   str(sp.default).lower() if isinstance(sp.default, bool) else fmt(sp.default))
        if sp.name.startswith('signals.'):
            continue
        text = sp.description + (f' (one of: {", ".join(sp.choices)})' if sp.choices else '')
        rng = ''
        if sp.lo is not None or sp.hi is not None:
            rng = f' [{fmt(sp.lo) if sp.lo is not None else ""}..' \
                  f'{fmt(sp.hi) if sp.hi is not None else ""}]'
        lines.append(f'  {sp.name} = {default}{rng}{" [runtime]" if sp.runtime else ""}')
        lines.append(f'      {text}')
    lines += ['  signals.<name>.topic / .type / .field / .scale  for every model input and '
              'output',
              '      which topic, message type and field carries the signal, and the factor to '
              'model units', '',
              'Example: ' + executable + ' --ros-args --params-file config/signals.yaml '
              f'--params-file config/{"estimator" if "estimator" in executable else "rmi"}'
              '.yaml']
    return '\n'.join(lines)


def wants_help(args: list[str] | None) -> bool:
    """Tell whether ``-h`` or ``--help`` comes before any ``--ros-args``."""
    argv = sys.argv[1:] if args is None else list(args)
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    return '-h' in argv or '--help' in argv


# after a stop signal: the spin loop ends within this (it wakes every 0.1 s), the node's close
# (which waits up to 120 s for a solve under way and writes its files) within the next, and the
# executor, node and context teardown within the last; past any of them the process exits
STOP_LOOP_S = 10.0
STOP_CLOSE_S = 150.0
STOP_TEARDOWN_S = 10.0


def _stop_watchdog(rfd: int, phases: dict[str, threading.Event], outcome: dict[str, int]
                   ) -> None:
    """
    End the process when a stop does not finish (a thread of its own).

    Woken by the signal itself (the interpreter's wakeup fd, written by its C-level handler,
    so even when the main thread is stuck in C code). A teardown that hangs (seen once in many
    stops: the DDS layer destroying entities while a peer leaves at the same moment) is ended
    with a warning and every thread's stack on stderr. The exit code is the node's own once
    its close has finished (``outcome['code']``: 0, or 1 when it could not write what it
    held); a node that keeps files (``outcome['writes']``) stuck before its close finished
    exits 1, since what it held may not be written; any other node exits 0.
    """
    try:
        os.read(rfd, 1)
    except OSError:   # pragma: no cover - the pipe went away with the process
        return
    for name, wait, what in (('closing', STOP_LOOP_S, 'the spin loop did not end'),
                             ('closed', STOP_CLOSE_S, 'the node did not close'),
                             ('done', STOP_TEARDOWN_S, 'the ROS teardown did not finish')):
        if not phases[name].wait(wait):
            if phases['done'].is_set():
                return
            import faulthandler
            closed = phases['closed'].is_set()
            code = outcome.get('code', 0) if closed else (1 if outcome.get('writes') else 0)
            lost = ('' if closed or not code else
                    '; what the node held since its last write may not be written')
            sys.stderr.write(f'warning: stop: {what} within {wait:g} s of the signal; exiting '
                             f'without it{lost} (where each thread was, most recent call '
                             'first):\n')
            faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
            sys.stderr.flush()
            os._exit(code)


def _arm_stop_watchdog() -> tuple[dict[str, threading.Event], dict[str, int]]:
    """
    Start :func:`_stop_watchdog` on the interpreter's signal wakeup fd.

    Returns its phases and the outcome it exits with (filled in by :func:`run`).
    """
    phases = {k: threading.Event() for k in ('closing', 'closed', 'done')}
    outcome: dict[str, int] = {'code': 0, 'writes': 0}
    rfd, wfd = os.pipe()
    os.set_blocking(wfd, False)
    signal.set_wakeup_fd(wfd)
    threading.Thread(target=_stop_watchdog, args=(rfd, phases, outcome), daemon=True,
                     name='stop-watchdog').start()
    return phases, outcome


#: the ``-p name:=value`` rules of the node's command line (values parsed as YAML, as rcl
#: does), set by :func:`run`
COMMAND_LINE_PARAMS: dict[str, Any] = {}


def command_line_params(argv: Sequence[str]) -> dict[str, Any]:
    """
    Return the ``-p`` / ``--param`` rules after ``--ros-args``: name -> value (YAML).

    Rules that name a node (``node:name:=value``) are left out; a value YAML cannot read is
    kept as its text (rcl refuses it before the node starts).
    """
    import yaml

    out: dict[str, Any] = {}
    ros, i, argv = False, 0, list(argv)
    while i < len(argv):
        a = argv[i]
        if a == '--ros-args':
            ros = True
        elif a == '--':
            ros = False
        elif ros and a in ('-p', '--param') and i + 1 < len(argv):
            name, sep, text = argv[i + 1].partition(':=')
            if sep and ':' not in name:
                try:
                    # a number YAML 1.1 reads another way than rcl (1_5, 1:30, 017, 0x10) is
                    # kept as text, for the parameter's check to refuse
                    value = text if odd_number(text) else yaml.safe_load(text)
                except yaml.YAMLError:
                    value = text
                # YAML 1.1's yes/no/on/off are not rcl's booleans: text, as rcl reads them
                if isinstance(value, bool) and text.strip().lower() not in ('true', 'false'):
                    value = text
                out[name] = value
            i += 1
        i += 1
    return out


def run(node_factory: Callable[[], Node], args=None,
        help_text: Callable[[], str] | None = None) -> int:
    """
    Init, spin and try_shutdown, with configuration errors as one line.

    Ctrl-C (SIGINT) or SIGTERM ends the node cleanly from any state, exit code 0 (or the
    node's ``exit_code`` after its ``close``: 1 when it could not write what it held). rclpy's own
    signal handler is not installed: it shuts the context down from another thread at once,
    while a callback or the node's worker may be publishing or logging; and an exception
    raised by the signal at an arbitrary point can surface from rclpy's C++ layer as another
    error. Here the signal only sets a flag; the executor wakes at least every 0.1 s and the
    loop ends after the callback under way. ``node.close()`` (when the node has one, e.g. to
    join a worker) runs while the context is still valid, then the node is destroyed and the
    context shut down.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    if help_text is not None and wants_help(args):
        return _print_help(help_text)
    stop = _catch_stop_signals()
    phases, outcome = _arm_stop_watchdog()
    global COMMAND_LINE_PARAMS
    COMMAND_LINE_PARAMS = command_line_params(sys.argv if args is None else args)
    if not _init_ros(args):
        return 2
    node = None
    executor = None
    code = 0
    try:
        node = node_factory()
        # a node that keeps files says how its stop went (``exit_code``)
        outcome['writes'] = int(hasattr(node, 'exit_code'))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and not stop:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ModelerrError as exc:   # configuration errors from the core (UsageError too)
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except Exception:  # noqa: BLE001 - the context went down under a callback: a stop
        if rclpy.ok():
            raise
    finally:
        phases['closing'].set()
        code = _close_node(node, executor, phases, outcome)
        phases['closed'].set()
        rclpy.try_shutdown()
        phases['done'].set()
    return code


def _print_help(help_text: Callable[[], str]) -> int:
    """Print the ``--help`` text; return the exit code, 0."""
    try:
        print(help_text(), flush=True)
    except BrokenPipeError:   # `--help | head`: the reader has all it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


def _catch_stop_signals() -> list[int]:
    """
    Install the SIGINT and SIGTERM handlers of :func:`run`.

    Returns the list each signal received is appended to (the spin loop ends when it is not
    empty).
    """
    stop: list[int] = []

    def interrupt(signum: int, frame: Any) -> None:
        stop.append(signum)

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    return stop


def _init_ros(args) -> bool:
    """Init rclpy without its signal handler; tell whether it went (else say why, one line)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - rcl's own argument errors (RCLError)
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'error: invalid ROS arguments: {first}', file=sys.stderr)
        return False
    return True


def _close_node(node: Node | None, executor: Any, phases: dict[str, threading.Event],
                outcome: dict[str, int]) -> int:
    """
    Close the node (its ``close``, when it has one), shut the executor down, destroy the node.

    Returns the node's ``exit_code`` (0 without a node): non-zero when it could not write what
    it held at the stop. Sets ``outcome['code']`` and ``phases['closed']`` for the watchdog.
    """
    if node is None:
        return 0
    close = getattr(node, 'close', None)
    if close is not None:
        close()
    # a node that could not write what it held at the stop says so (e.g. 1)
    code = int(getattr(node, 'exit_code', 0) or 0)
    outcome['code'] = code
    phases['closed'].set()
    if executor is not None:
        executor.shutdown(timeout_sec=1.0)
    node.destroy_node()
    return code
