"""What the two nodes share: parameters for the model and the signals, QoS, the subscriptions.

Topic names are relative (``modelerr/...``) so that a namespace or a remap moves them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from ..core.errors import UsageError
from ..core.model import LinearModel, load_model
from ..ingest import TopicRouter
from ..signals import sampler_settings, signal_specs

ESTIMATE_TOPIC = 'modelerr/estimate'
TOLERANCES_TOPIC = 'modelerr/tolerances'
MODEL_TOPIC = 'modelerr/model'
INTERVALS_TOPIC = 'modelerr/intervals'
ALARM_TOPIC = 'modelerr/alarm'
DIAGNOSTICS_TOPIC = '/diagnostics'


def latched() -> QoSProfile:
    """Reliable, transient_local, depth 1: a late subscriber gets the latest message."""
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      history=HistoryPolicy.KEEP_LAST)


def stream_qos(depth: int, reliability: str = 'reliable') -> QoSProfile:
    """Volatile, keep-last ``depth``, reliable or best-effort."""
    rel = {'reliable': ReliabilityPolicy.RELIABLE,
           'best_effort': ReliabilityPolicy.BEST_EFFORT}.get(reliability)
    if rel is None:
        raise UsageError(f'qos_reliability {reliability!r} is unknown: use reliable or '
                         'best_effort')
    return QoSProfile(depth=max(1, int(depth)), reliability=rel,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def declare(node: Node, name: str, default: Any, description: str,
            dynamic: bool = False) -> Any:
    """Declare a parameter with a description and return its value."""
    desc = ParameterDescriptor(description=description, dynamic_typing=dynamic)
    return node.declare_parameter(name, default, desc).value


def declare_untyped(node: Node, name: str, description: str) -> Any:
    """A parameter whose type the params file decides (e.g. an int or a float scale)."""
    desc = ParameterDescriptor(description=description, dynamic_typing=True)
    return node.declare_parameter(name, None, desc).value


def default_model() -> LinearModel:
    """The F-16 reference model shipped with the package."""
    from ..examples.f16 import f16_model

    return f16_model()


def load_node_model(path: str) -> LinearModel:
    """The model file, or the shipped F-16 model when ``path`` is empty."""
    return default_model() if not path else load_model(path)


def declare_signals(node: Node, model: LinearModel) -> dict[str, Any]:
    """Declare ``signals.<name>.*`` for every model input and output and ``sampling.*``;
    return them flattened."""
    params: dict[str, Any] = {}
    for name in list(model.inputs) + list(model.outputs):
        kind = 'input' if name in model.inputs else 'output'
        for key, desc in (('topic', f'topic carrying model {kind} {name!r}'),
                          ('type', 'message type of that topic, e.g. sensor_msgs/msg/Imu'),
                          ('field', f'field path to {name!r} in that message, e.g. '
                                    'angular_velocity.y, position[elevator], '
                                    'quaternion.pitch')):
            params[f'signals.{name}.{key}'] = declare(node, f'signals.{name}.{key}', '', desc)
        scale = declare_untyped(node, f'signals.{name}.scale',
                                f'factor from the field to the model units of {name!r} '
                                '(default 1)')
        params[f'signals.{name}.scale'] = scale
    params['sampling.tolerance_s'] = declare_untyped(
        node, 'sampling.tolerance_s', 'largest distance (s) between an output message and the '
        'grid instant it is used for (default dt/2)')
    params['sampling.mode'] = declare(node, 'sampling.mode', 'nearest',
                                      'output sampling: nearest or linear')
    params['sampling.max_gap_s'] = declare_untyped(
        node, 'sampling.max_gap_s', 'longest input hold and longest wait for a stalled signal '
        '(s); a longer gap ends the record (default 5 dt)')
    params['sampling.wait_s'] = declare_untyped(
        node, 'sampling.wait_s', 'longest wait (s of stamp time) for a signal lagging behind '
        'the others before its value counts as missing (default max(2 s, max_gap))')
    return params


@dataclass(frozen=True)
class InputConfig:
    """Parameters both nodes share: how they subscribe, report and start records."""

    diagnostics_period_s: float
    qos_depth: int
    qos_reliability: str
    record_start: str
    warmup_s: float

    def qos(self) -> QoSProfile:
        """QoS of the signal subscriptions."""
        return stream_qos(self.qos_depth, self.qos_reliability)

    def warmup(self, model: LinearModel) -> int:
        """Warm-up length in samples (0 when records start from the model's x0)."""
        from ..core.initial import warmup_samples

        return warmup_samples(model.dt, self.warmup_s) if self.record_start == 'estimate' else 0


def read_input_config(node: Node, warmup_note: str) -> InputConfig:
    """Declare and check the shared parameters; ``warmup_note`` says what the warm-up
    samples do in this node."""
    from ..core.initial import START_MODES

    cfg = InputConfig(
        diagnostics_period_s=float(declare(node, 'diagnostics_period_s', 1.0, 'seconds '
                                           'between status messages on /diagnostics',
                                           dynamic=True)),
        qos_depth=int(declare(node, 'qos_depth', 1000, 'subscription queue depth')),
        qos_reliability=declare(node, 'qos_reliability', 'reliable',
                                'reliable or best_effort'),
        record_start=declare(node, 'record_start', 'model', 'initial state of a new record: '
                             "model (the model's x0, e.g. trim at takeoff) or estimate (fitted "
                             'to the first warmup_s of outputs, for a start mid-flight)'),
        warmup_s=float(declare(node, 'warmup_s', 20.0, 'seconds of data used to fit the '
                               f'initial state when record_start is estimate ({warmup_note})',
                               dynamic=True)),
    )
    if cfg.record_start not in START_MODES:
        raise UsageError(f'record_start {cfg.record_start!r} is unknown: use one of '
                         f'{START_MODES}')
    if cfg.record_start == 'estimate' and not cfg.warmup_s > 0:
        raise UsageError(f'warmup_s = {cfg.warmup_s} must be > 0 when record_start is '
                         'estimate')
    return cfg


SAMPLE_LEVEL = ('record_reset', 'time_reset', 'output_missing')


def sampler_status(sampler: Any) -> dict[str, Any]:
    """The sampler's counts for /diagnostics: ``rejected_<reason>`` for dropped messages,
    the sample-level events under their own names."""
    vals: dict[str, Any] = {'messages_accepted': sampler.accepted}
    for reason, v in sampler.counts.items():
        vals[reason if reason in SAMPLE_LEVEL else f'rejected_{reason}'] = v
    return vals


def model_and_router(node: Node, model_file: str) -> tuple[LinearModel, TopicRouter]:
    """Load the model, declare its signal parameters and build the router."""
    model = load_node_model(model_file)
    return model, make_router(model, declare_signals(node, model))


def make_router(model: LinearModel, params: dict[str, Any]) -> TopicRouter:
    """Signals and sampler from declared parameters (UsageError names what is wrong)."""
    return TopicRouter(model, signal_specs(model, params), sampler_settings(model, params))


def subscribe_signals(node: Node, router: TopicRouter, qos: QoSProfile,
                      handler: Callable[[str, Any], None], group=None) -> list:
    """One subscription per configured topic; ``handler(topic, msg)``.

    An unexpected error in the handler is logged (throttled) and counted in
    ``router.sampler.counts['internal_error']``; it never ends the node.
    """
    def safe(topic: str, msg: Any) -> None:
        try:
            handler(topic, msg)
        except Exception as exc:  # noqa: BLE001 - keep the node and its data alive
            router.sampler.reject('internal_error')
            node.get_logger().error(f'message on {topic} not processed: '
                                    f'{type(exc).__name__}: {exc}', throttle_duration_sec=5.0)

    subs = []
    for topic, cls in router.types.items():
        subs.append(node.create_subscription(cls, topic, lambda msg, t=topic: safe(t, msg),
                                             qos, callback_group=group))
    return subs


def run(node_factory: Callable[[], Node], args=None) -> int:
    """Jazzy's init / spin / try_shutdown, with configuration errors as one line."""
    import sys

    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        rclpy.init(args=args)
    except Exception as exc:  # noqa: BLE001 - rcl's own argument errors (RCLError)
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'error: invalid ROS arguments: {first}', file=sys.stderr)
        return 2
    node = None
    try:
        node = node_factory()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except UsageError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - configuration errors from the core
        from ..core.errors import ModelerrError

        if isinstance(exc, ModelerrError):
            print(f'error: {exc}', file=sys.stderr)
            return 2
        raise
    finally:
        if node is not None:
            close = getattr(node, 'close', None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
