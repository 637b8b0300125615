"""stem_node: write a stage of the STEM process graph in Python.

A stage is one process of the graph (`stem launch --swap ROLE="python3 my_stage.py"`). This
module does what every stage must do so that the others accept it (docs/graph.md, "The swap
contract"):

- join the run's iceoryx2 universe (this user's prefix and root, as the Rust stages) as a node
  named `<run>:<role>`;
- open each topic's services with the graph's settings (`stem_msgs.TOPICS`, generated from the
  Rust QoS): a publish-subscribe service `stem/<run>/<topic>` and an event service of the same
  name that carries the wake-ups;
- publish with a stamped header (tick, simulated time, role, compute time, publish stamp) and
  notify the subscribers after each send;
- be counted for readiness: the physics starts tick 0 once every topic has its publishers and
  subscribers, so a stage opens its ports before its first wait;
- send the end-of-run report when the state says the run is done, and stay until the recorder
  has read it.

A stage is a few dozen lines on top of it (python/stages/lidar.py, python/stages/follower.py):

    stage = Stage("lidar-2")
    state = stage.subscribe("state")
    scans = stage.publish("scan/2")
    for msg in stage.messages(state):          # ends when the run is done or SIGTERM
        ...
        stage.send(scans, msg.header.tick, msg.header.t, compute_ns, fill)
    stage.finish()                              # the report, then linger

The role flags (`--scenario`, `--run`, `--rate`, `--stall`) are parsed as the Rust stages
parse them; `stage.scenario` is the resolved scenario (`stem check --json`).
"""

import argparse
import ctypes
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time

_HERE = os.path.dirname(os.path.abspath(__file__))
_BINDINGS = os.path.join(os.path.dirname(_HERE), "bindings")
if _BINDINGS not in sys.path:
    sys.path.insert(0, _BINDINGS)

import iceoryx2 as iox  # noqa: E402
import stem_msgs  # noqa: E402

#: How long one wait lasts before the stage looks at its inputs again (the Rust stages' POLL).
POLL_S = 0.1


def now_ns():
    """CLOCK_MONOTONIC in ns: the clock every stage stamps with (stem_runtime::now_ns)."""
    return time.clock_gettime_ns(time.CLOCK_MONOTONIC)


def stem_exe():
    """The `stem` command: `$STEM_EXE` (set by `stem launch` for its children), else next to
    the repository's release build, else on PATH."""
    exe = os.environ.get("STEM_EXE")
    if exe:
        return exe
    built = os.path.join(os.path.dirname(_HERE), "target", "release", "stem")
    if os.access(built, os.X_OK):
        return built
    found = shutil.which("stem")
    if found:
        return found
    raise StageError("cannot find the `stem` command: set STEM_EXE or build it")


def load_scenario(path):
    """The scenario as the stack resolves it (`stem check PATH --json`)."""
    out = subprocess.run(
        [stem_exe(), "check", str(path), "--json"], capture_output=True, text=True
    )
    if out.returncode != 0:
        raise StageError(out.stderr.strip() or f"stem check {path} failed")
    return json.loads(out.stdout)


class StageError(Exception):
    """A problem a stage reports and exits with (exit 2 for input, 1 otherwise)."""


def _config():
    """This user's iceoryx2 config: the prefix `STEM_IPC_PREFIX` (default `stem<uid>_`) and the
    root `$TMPDIR/stem-<uid>/iceoryx2/`, as stem_runtime::config."""
    iox.set_log_level_from_env_or(iox.LogLevel.Error)
    uid = os.getuid()
    prefix = os.environ.get("STEM_IPC_PREFIX", f"stem{uid}_")
    root = os.path.join(tempfile.gettempdir(), f"stem-{uid}", "iceoryx2")
    os.makedirs(root, mode=0o700, exist_ok=True)
    cfg = iox.config.global_config()
    g = cfg.global_cfg
    g.prefix = iox.FileName.new(prefix)
    g.root_path = iox.Path.new(root + "/")
    return cfg


def sn_type(t):
    """The name iceoryx2 registers payload type `t` under."""
    return t.type_name() if hasattr(t, "type_name") else t.__name__


def role_bytes(role):
    """A role as the header carries it (16 bytes, UTF-8, zero padded)."""
    b = role.encode()[:16]
    return (ctypes.c_uint8 * 16)(*b)


def header_role(h):
    """The role of a received header."""
    return bytes(h.role).rstrip(b"\0").decode(errors="replace")


class Port:
    """A topic's publisher or subscriber with its notifier or listener."""

    def __init__(self, topic, msg_type, port, event):
        self.topic = topic
        self.type = msg_type
        self.port = port
        self.event = event


class Stage:
    """One stage of a run: its node, its ports, its flags and its report."""

    def __init__(self, role, description=None, add_args=None, argv=None):
        parser = argparse.ArgumentParser(description=description or f"STEM stage {role}")
        parser.add_argument("--scenario", required=True, help="scenario file (TOML)")
        parser.add_argument("--run", default="default", help="run name (service prefix)")
        parser.add_argument(
            "--rate", default="lockstep", help="pacing: lockstep, realtime or xN"
        )
        parser.add_argument("--stall", default=None, help="fault injection TICK:MS")
        if add_args is not None:
            add_args(parser)
        self.args = parser.parse_args(argv)
        self.role = role(self.args) if callable(role) else role
        self.run = self.args.run
        self.stall = None
        if self.args.stall:
            t, ms = self.args.stall.split(":")
            self.stall = (int(t), int(ms))
        self.scenario = load_scenario(self.args.scenario)
        self.nd = self.scenario["nd"]
        self.config = _config()
        name = iox.NodeName.new(f"{self.run}:{self.role}")
        self.node = (
            iox.NodeBuilder.new()
            .name(name)
            .config(self.config)
            .signal_handling_mode(iox.SignalHandlingMode.HandleTerminationRequests)
            .create(iox.ServiceType.Ipc)
        )
        self.waitset = (
            iox.WaitSetBuilder.new()
            .signal_handling_mode(iox.SignalHandlingMode.HandleTerminationRequests)
            .create(iox.ServiceType.Ipc)
        )
        self._guards = []
        self._report = None
        self.last_tick = 0
        self.edges = {}
        self.compute = []
        self.stopped = False

    # -- services -------------------------------------------------------------------------

    def _name(self, topic):
        return iox.ServiceName.new(f"stem/{self.run}/{topic}")

    def _pubsub(self, topic):
        msg_type, (buffer, subs, history, pubs, safe, _) = stem_msgs.topic_type_and_qos(topic)
        try:
            return msg_type, self._open(topic, msg_type, buffer, subs, history, pubs, safe)
        except Exception as e:  # noqa: BLE001 - iceoryx2's errors are their own classes
            raise StageError(
                f"{self.role}: cannot open topic `{topic}` with payload {msg_type.__name__} "
                f"({ctypes.sizeof(msg_type)} bytes, type name {sn_type(msg_type)}): {e}. "
                "IncompatibleTypes means the graph's service has another payload type, size "
                "or alignment (regenerate bindings/stem_msgs.py); other errors name the "
                "setting that differs from stem_msgs.TOPICS"
            ) from e

    def _open(self, topic, msg_type, buffer, subs, history, pubs, safe):
        return (
            self.node.service_builder(self._name(topic))
            .publish_subscribe(msg_type)
            .max_publishers(pubs)
            .max_subscribers(subs)
            .max_nodes(stem_msgs.MAX_NODES)
            .subscriber_max_buffer_size(buffer)
            .subscriber_max_borrowed_samples(stem_msgs.BORROWED_SAMPLES)
            .history_size(history)
            .enable_safe_overflow(safe)
            .open_or_create()
        )

    def _event(self, topic):
        _, qos = stem_msgs.topic_type_and_qos(topic)
        return (
            self.node.service_builder(self._name(topic))
            .event()
            .max_listeners(stem_msgs.MAX_LISTENERS)
            .max_notifiers(qos[5])
            .max_nodes(stem_msgs.MAX_NODES)
            .open_or_create()
        )

    def publish(self, topic):
        """A publisher of `topic` and its notifier."""
        msg_type, svc = self._pubsub(topic)
        pub = (
            svc.publisher_builder()
            .max_loaned_samples(stem_msgs.LOANED_SAMPLES)
            .backpressure_strategy(iox.BackpressureStrategy.RetryUntilDelivered)
            .create()
        )
        return Port(topic, msg_type, pub, self._event(topic).notifier_builder().create())

    def subscribe(self, topic, wake=True):
        """A subscriber of `topic` and its listener; with `wake`, its notifications wake
        [`Stage.wait`]."""
        msg_type, svc = self._pubsub(topic)
        sub = svc.subscriber_builder().create()
        listener = self._event(topic).listener_builder().create()
        if wake:
            self._guards.append(self.waitset.attach_notification(listener))
        return Port(topic, msg_type, sub, listener)

    # -- receiving --------------------------------------------------------------------------

    def wait(self, timeout_s=POLL_S):
        """Waits for a wake-up (or the timeout); False when SIGTERM or SIGINT asked to stop."""
        _, result = self.waitset.wait_and_process_with_timeout(
            iox.Duration.from_secs_f64(timeout_s)
        )
        if result in (iox.WaitSetRunResult.TerminationRequest, iox.WaitSetRunResult.Interrupt):
            self.stopped = True
            return False
        return True

    def drain(self, port):
        """Every message waiting on `port`, oldest first, as copies (the samples are returned to
        the publisher at once). Clears the port's pending wake-ups."""
        try:
            port.event.try_wait()
        except Exception:  # noqa: BLE001 - a wake-up lost is harmless, the samples are read
            pass
        out = []
        while True:
            sample = port.port.receive()
            if sample is None:
                return out
            recv = now_ns()
            msg = port.type()
            ctypes.memmove(ctypes.byref(msg), sample.payload_ptr, ctypes.sizeof(port.type))
            sample.delete()
            h = msg.header
            edge = f"{header_role(h)}->{self.role}"
            self.edges.setdefault(edge, (ctypes.sizeof(port.type), []))[1].append(
                max(0, recv - h.stamp_ns)
            )
            out.append(msg)

    def states(self, port):
        """Yields every state of the run in order until one says the run is done (or the stage
        is asked to stop); the last tick seen is kept for the report."""
        while True:
            for m in self.drain(port):
                self.last_tick = m.header.tick
                if m.flags & stem_msgs.FLAG_DONE:
                    return
                yield m
            if not self.wait():
                return

    # -- sending ----------------------------------------------------------------------------

    def send(self, port, tick, t, compute_ns, fill):
        """Loans a sample of `port`, lets `fill(msg)` write the payload, stamps the header and
        sends it, then wakes the subscribers."""
        if self.stall is not None and self.stall[0] == tick:
            time.sleep(self.stall[1] / 1000.0)
        uninit = port.port.loan_uninit()
        msg = port.type.from_address(uninit.payload_ptr)
        ctypes.memset(uninit.payload_ptr, 0, ctypes.sizeof(port.type))
        fill(msg)
        h = msg.header
        h.tick = tick
        h.t = t
        h.role = role_bytes(self.role)
        h.compute_ns = compute_ns
        h.stamp_ns = now_ns()
        uninit.assume_init().send()
        port.event.notify()

    def timed(self, compute_ns):
        """Records one compute time of the stage, ns (the report's `compute`)."""
        self.compute.append(compute_ns)

    # -- the end ----------------------------------------------------------------------------

    def finish(self, extra=None):
        """Publishes the end-of-run report (role, latency, `extra`) on `report` and waits (at
        most 5 s) until the recorder has read it. Does nothing after a stop request (the
        launcher is gone or ending the run)."""
        if self.stopped:
            return
        report = self.publish("report")
        body = {"role": self.role, "latency": self._latency(), "rejected": []}
        body.update(extra or {})
        text = json.dumps(body).encode()
        if len(text) > stem_msgs.REPORT_BYTES:
            raise StageError(f"{self.role}: report of {len(text)} bytes is too long")

        def fill(m):
            m.len = len(text)
            ctypes.memmove(m.json, text, len(text))

        self.send(report, self.last_tick, 0.0, 0, fill)
        _, svc = self._pubsub("report")
        until = time.monotonic() + 5.0
        while time.monotonic() < until and svc.dynamic_config.number_of_subscribers > 0:
            time.sleep(0.005)

    def _latency(self):
        def pct(ns):
            v = sorted(ns)
            if not v:
                return {"n": 0, "p50_us": 0.0, "p90_us": 0.0, "p99_us": 0.0, "max_us": 0.0}

            def rank(q):
                # Nearest rank, as stem_runtime::percentiles_us.
                i = min(max(math.ceil(q * len(v)), 1), len(v)) - 1
                return v[i] * 1e-3

            return {
                "n": len(v),
                "p50_us": rank(0.5),
                "p90_us": rank(0.9),
                "p99_us": rank(0.99),
                "max_us": rank(1.0),
            }

        edges = {}
        for k, (nbytes, ns) in self.edges.items():
            e = pct(ns)
            e["bytes"] = nbytes
            edges[k] = e
        return {"edges": edges, "compute": pct(self.compute)}


def main(run):
    """Runs `run()` and exits as the Rust stages do: 0 when it ends, 2 for a StageError whose
    cause is the input, 1 for anything else, with one line on stderr naming the problem."""
    try:
        run()
    except StageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(0)
