"""Runs a preset's episodes into the results store, skipping the ones already there.

Episodes run in local worker processes (``workers`` > 1, each single-threaded) or in this
process (``workers`` = 1); either way only this process writes, one row per finished
episode, each in its own transaction. A crash, a kill or Ctrl-C therefore loses at most the
episodes in flight, and a re-run picks up from the rows that are there.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import subprocess
import sys
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from bench.config import Config, save_configs
from bench.store import EpisodeKey, ResultsStore


@dataclasses.dataclass(frozen=True, kw_only=True)
class Task:
    """One episode to run."""

    key: EpisodeKey
    seed: int


def plan(p: Config, methods) -> list[Task]:
    """Every episode of the design for ``methods``, grouped so that one world serves many in a row."""
    hashes = {m: p.config_hash(m) for m in methods}
    return [Task(key=EpisodeKey(method=m, scene=s, object=o, motion=mo, run=r, config_hash=hashes[m]), seed=p.seed + r)
            for s, o in p.scene_objects() for mo in p.design.motions for r in range(p.design.runs) for m in methods]


def code_version() -> str:
    """The package version and, in a git checkout, its commit (with '+dirty' if tracked files changed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("paparazzo")
    except PackageNotFoundError:
        v = "unknown"
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        rev = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev, dirty = "", ""
    return f"{v}+{rev}{'.dirty' if dirty else ''}" if rev else v


def preflight(p: Config, progress: bool = True) -> int:
    """Everything an episode of ``p`` would find wrong, found before anything is written: each
    scene-object pair that may not place built as an episode builds it (a user's mesh loaded and
    checked: a missing or malformed file, NaN vertices, bad faces, an implausible size) and every
    run's start placed in it. The pairs that may not place: a pair with a user mesh, or every pair
    when the start's, the agent's or the motion step's settings are not the defaults (the built-in
    pairs place and step at the defaults: tests/test_sim_motion.py). A ConfigError names what
    failed (a mesh's MeshLoadError becomes one). Returns the pairs placed."""
    from pz.config import ConfigError
    from pz.sim import AgentConfig, InitConfig, MeshLoadError, MotionConfig, World

    m = MotionConfig()  # the collision test's bound reads the step and the speed range
    default_start = (p.sim.init == InitConfig() and p.sim.agent == AgentConfig() and p.sim.motion.step_m == m.step_m
                     and p.sim.motion.speed_range == m.speed_range)
    pairs = [(s, o) for s, o in p.scene_objects() if not default_start or s in p.scenes or o in p.objects]
    # the collision test's bound on a step is strictest for cbb (its fastest curve), so one motion checks all
    motion = "cbb" if "cbb" in p.design.motions else p.design.motions[0]
    for s, o in pairs:
        if progress:
            print(f"checking {s} / {o}: the meshes and {p.design.runs} start(s)", file=sys.stderr)
        try:  # the world loads and checks the pair's meshes as an episode's would
            world = World(p.sim_config(s, o, motion))
        except MeshLoadError as err:
            raise ConfigError(str(err)) from None
        for r in range(p.design.runs):
            world.reset(p.seed + r)
    return len(pairs)


@functools.lru_cache(maxsize=2)
def _world(sim):
    from pz.sim import World

    return World(sim)


def episode(p: Config, task: Task, observers=(), progress=None):
    """Run one episode of the configuration: (its EpisodeResult, the policy after it, the world);
    ``observers`` (recordings) and ``progress`` as ``pz.episode.run_episode`` takes them."""
    from pz.episode import run_episode
    from pz.policies import make_policy

    k = task.key
    world = _world(p.sim_config(k.scene, k.object, k.motion))
    policy = make_policy(k.method, **p.policy_configs(k.method))
    r = run_episode(world, policy, task.seed, p.episode, p.pipeline_config(k.method), progress=progress,
                    observers=observers)
    return r, policy, world


def run_task(p: Config, task: Task, pictures: str | None = None) -> tuple[EpisodeKey, dict, list]:
    """One episode: (its key, its summary figures, its coverage curve); with ``pictures`` (a
    folder), also its top-down map as a PNG there."""
    k = task.key
    r, policy, world = episode(p, task)
    if pictures:
        from bench.pictures import episode_map

        name = f"{k.method}_{k.scene}_{k.object}_{k.motion}_{k.run}.png"
        episode_map(r, world.scene.occupancy, os.path.join(pictures, name), getattr(policy, "chosen", ()),
                    f"{k.method} / {k.scene} / {k.object} / {k.motion} / run {k.run}: coverage {r.coverage:.1f} %")
    metrics = r.summary()
    metrics["seed"] = task.seed
    return k, metrics, [round(float(c), 4) for c in r.curve]


_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "PZ_TAICHI_THREADS")  # one each


class RunError(RuntimeError):
    """The run stopped short; every episode that finished is stored."""


class EpisodeFailed(RunError):
    """Some episodes raised; the others are stored. ``failures``: [(key, message)]."""

    def __init__(self, failures: list, ran: int):
        self.failures, self.ran = failures, ran
        lines = [f"  {k.method} {k.scene} {k.object} {k.motion} run {k.run}: {msg}" for k, msg in failures[:10]]
        more = f"\n  ... and {len(failures) - 10} more" if len(failures) > 10 else ""
        super().__init__(f"{len(failures)} episode(s) failed and were not stored ({ran} others were; a re-run "
                         f"tries the failed ones again, --no-run reports the stored ones):\n" + "\n".join(lines) + more)


def run(p: Config, methods, store: ResultsStore, workers: int = 1, progress: bool = True,
        pictures: str | None = None, ray_address: str | None = None) -> int:
    """Run the preset's missing episodes for ``methods`` into ``store``; returns how many ran.

    With ``ray_address`` the episodes run as Ray tasks: "local" starts a Ray instance of
    ``workers`` CPUs on this machine, anything else is the address of a running cluster. A task
    whose worker dies is retried (``RAY_RETRIES`` times); the rows are those the local runner
    writes for the same seeds.

    An episode that raises is reported with its key and stored nowhere; the others go on, and
    EpisodeFailed lists the failures at the end."""
    from tqdm import tqdm

    save_configs(p, methods, store.path.parent)
    done = store.keys()
    todo = [t for t in plan(p, methods) if t.key not in done]
    if not todo:
        return 0
    version = code_version()
    bar = tqdm(total=len(todo), unit="episode", desc=f"{p.name}", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    failures = []

    def finish(task: Task, get) -> None:
        try:
            key, metrics, curve = get()
        except BrokenProcessPool:
            raise
        except Exception as err:  # noqa: BLE001 - reported with the episode's key, the run goes on
            failures.append((task.key, f"{type(err).__name__}: {err}"))
        else:
            store.put(key, metrics, curve, version, p.name)
        bar.update()

    try:
        if ray_address is not None:
            _run_ray(p, todo, ray_address, workers, finish, pictures)
        elif workers <= 1:
            for t in todo:
                finish(t, functools.partial(run_task, p, t, pictures))
        else:
            _run_pool(p, todo, workers, finish, pictures)
    except BrokenProcessPool as err:
        raise RunError(
            f"a worker process died ({err}); the finished episodes are stored in {store.path}: "
            f"run again to go on, or with --workers 1 to see the episode that kills it") from err
    finally:
        bar.close()
    if failures:
        raise EpisodeFailed(failures, len(todo) - len(failures))
    return len(todo)


def die_with_parent(parent: int) -> None:
    """A worker's initializer: end this process when ``parent`` is gone (killed by SIGKILL, the
    OOM killer, a scheduler), so no worker is left computing for nobody. Linux ends it at once
    (PR_SET_PDEATHSIG); elsewhere, and as a fallback, a thread checks the parent twice a second."""
    import ctypes
    import threading
    import time

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, 9)  # PR_SET_PDEATHSIG, SIGKILL
    except (OSError, AttributeError):
        pass

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(3)

    if os.getppid() != parent:
        os._exit(3)
    threading.Thread(target=watch, daemon=True, name="die-with-parent").start()


def _run_pool(p: Config, todo, workers: int, finish, pictures: str | None) -> None:
    """The episodes in ``workers`` spawned processes, one thread each; ``finish`` stores each.
    If this process stops (Ctrl-C, SIGTERM, an error), the workers are ended at once: the
    episodes they had in hand are lost, the stored ones kept."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # open3d, taichi and gtsam do not survive a fork
    saved = {v: os.environ.get(v) for v in _THREAD_VARS}
    os.environ.update({v: "1" for v in _THREAD_VARS})  # the workers inherit it
    pool = ProcessPoolExecutor(workers, mp_context=ctx, initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        pending = {}
        queue = list(reversed(todo))
        while queue or pending:
            while queue and len(pending) < 2 * workers:  # a short queue: a kill loses little
                t = queue.pop()
                pending[pool.submit(run_task, p, t, pictures)] = t
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                finish(pending.pop(f), f.result)
        pool.shutdown(wait=True)
    except BaseException:
        _end_workers(pool)
        raise
    finally:
        for v, old in saved.items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old


def _end_workers(pool: ProcessPoolExecutor) -> None:
    """Terminate a pool's worker processes now instead of waiting for their episodes to end."""
    procs = list((getattr(pool, "_processes", None) or {}).values())  # the executor offers no public handle
    for proc in procs:
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        proc.join(timeout=5)


WORKER_BYTES = int(0.75 * 2**30)  # a worker's peak memory, measured about 0.65 GB (docs/benchmark.md#workers)


def worker_cap(requested: int) -> tuple[int, str | None]:
    """How many local workers this machine can run at once: at most one per core and as many as
    the available memory holds at WORKER_BYTES each; with a warning when that is fewer than asked."""
    cores = usable_cores()
    avail = _available_bytes()
    by_memory = max(1, avail // WORKER_BYTES) if avail is not None else requested
    cap = max(1, min(requested, cores, by_memory))
    if cap >= requested:
        return requested, None
    mem = f", {avail / 2**30:.1f} GiB available at about {WORKER_BYTES / 2**30:.2f} GiB each" if avail else ""
    return cap, (f"warning: --workers {requested} is more than this machine runs at once ({cores} cores{mem}); "
                 f"using {cap}")


def usable_cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _available_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


RAY_CONNECT_TIMEOUT_S = 5.0  # how long a cluster's address may take to answer before the run is refused


def check_ray_address(address: str | None) -> None:
    """Refuse, before anything is written, an address that is not HOST:PORT (or ray://HOST:PORT)
    or at which nothing answers within RAY_CONNECT_TIMEOUT_S: Ray itself would retry for ever.
    "local" (start an instance here) and "auto" (Ray's own lookup) pass."""
    import socket

    from pz.config import ConfigError

    if address is None or address in ("local", "auto"):
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--ray {address!r} is not an address: give HOST:PORT (or ray://HOST:PORT) of a running "
                          f"cluster, as `ray start --head` prints it, or --ray alone for an instance on this machine")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as err:
        raise ConfigError(f"--ray {address}: no Ray cluster answers there ({err.strerror or err}, within "
                          f"{RAY_CONNECT_TIMEOUT_S:g} s): start one with `ray start --head`, or leave out the "
                          f"address to run on this machine") from None


RAY_RETRIES = 3  # times Ray reruns a task whose worker process died


def _run_ray(p: Config, todo, address: str, workers: int, finish, pictures: str | None) -> None:
    """The episodes as Ray tasks (one CPU and one thread each); ``finish`` stores each here, in
    the driver. A Ray instance started here is shut down at the end; a cluster's is left."""
    try:
        import ray
    except ImportError as err:
        raise RunError("--ray needs Ray, an optional dependency: pip install '.[ray]' (without --ray the "
                       "local process pool runs the episodes)") from err
    from ray.exceptions import RayError

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {v: "1" for v in _THREAD_VARS}
    opts = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    started = not ray.is_initialized()
    if started and address == "local":
        path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
        # address="local": a new instance even where `ray start` left a cluster (or its record) on this machine
        ray.init(address="local", num_cpus=max(workers, 1), runtime_env={"env_vars": env | {"PYTHONPATH": path}},
                 **opts)
    elif started:  # a cluster: its nodes get this checkout's code (not its environment or outputs)
        excludes = [".venv", "out", ".git", "**/__pycache__"]
        try:
            ray.init(address=address, runtime_env={"working_dir": root, "excludes": excludes, "env_vars": env},
                     **opts)
        except ConnectionError as err:  # something answers there, but not a Ray cluster's GCS
            from pz.config import ConfigError

            raise ConfigError(f"--ray {address}: {err} (something answers there, but not a Ray cluster)") from None
    try:
        task = ray.remote(num_cpus=1, max_retries=RAY_RETRIES, retry_exceptions=False)(run_task)
        cap = 2 * max(int(ray.cluster_resources().get("CPU", 1)), 1)  # a short queue: an interrupt loses little
        queue = list(reversed(todo))
        pending = {}
        while queue or pending:
            while queue and len(pending) < cap:
                t = queue.pop()
                pending[task.remote(p, t, pictures)] = t
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                finish(pending.pop(ref), functools.partial(_ray_result, ray, ref, RayError))
    finally:
        if started:
            ray.shutdown()


def _ray_result(ray, ref, RayError):
    """A finished task's value; a task that failed for good is an error naming Ray's reason."""
    try:
        return ray.get(ref)
    except RayError as err:
        cause = getattr(err, "cause", None)
        if isinstance(cause, Exception):  # the episode itself raised: report its own error
            raise cause from None
        raise RuntimeError(f"Ray: {type(err).__name__}: {str(err).splitlines()[0]}") from None
