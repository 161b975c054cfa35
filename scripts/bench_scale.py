#!/usr/bin/env python3
"""Scale-out timings: one view rendered by 1, 2 and 4 single-threaded
workers per cloud, each cloud timed on its own, against the servers
rendering alone on one thread.

Both servers and the workers run as processes of a release build
(target/release/3dcrypt), each cloud on a nats-server of its own (Debian's
package; start-nats.sh installs it) and a directory store. For each run
the public cloud's workers render while the private cloud's wait; the
private cloud's workers are started once the public render is complete,
so that each cloud's time is its own on this machine's cores:

- public: from the job's acceptance to its partial render complete
  (the public cloud's log);
- private: from its workers' start to the job finished (the private
  cloud's log).

Usage: scripts/bench_scale.py [--phantom 24] [--image 48] [--reps 3]
[--workers 1,2,4] [--json]. Prints medians; --json prints every run.
"""

import argparse
import datetime
import json
import os
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXE = os.path.join(ROOT, "target", "release", "3dcrypt")


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(*args, **kw):
    return subprocess.run([EXE, *args], check=True, capture_output=True, text=True, **kw)


def stamp(line):
    t = line.split()[0].rstrip("Z")
    return datetime.datetime.fromisoformat(t[:26]).replace(tzinfo=datetime.timezone.utc).timestamp()


def wait_line(path, pattern, after, timeout=3600):
    """The timestamp of the first log line matching `pattern` at or after
    `after` seconds."""
    rx = re.compile(pattern)
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            with open(path) as f:
                for line in f:
                    if rx.search(line):
                        try:
                            ts = stamp(line)
                        except ValueError:
                            continue
                        if ts >= after:
                            return ts
        except FileNotFoundError:
            pass
        time.sleep(0.1)
    sys.exit(f"timed out waiting for {pattern!r} in {path}")


class Deployment:
    def __init__(self, root, phantom):
        self.root = root
        self.procs = []
        self.p = lambda s: os.path.join(root, s)
        self.nats = {}
        for cloud in ("public", "private"):
            port = free_port()
            d = self.p(f"nats-{cloud}")
            os.makedirs(d)
            self.procs.append(subprocess.Popen(
                ["nats-server", "-a", "127.0.0.1", "-p", str(port), "-js", "-sd", d],
                stdout=subprocess.DEVNULL, stderr=open(d + ".log", "w")))
            self.nats[cloud] = f"nats://127.0.0.1:{port}"
        time.sleep(1)
        run("kma", "init", "--dir", self.p("kma"), "--modulus-bits", "1024", "--plain-primes")
        for c in ("public", "private"):
            run("kma", "server", c, "--dir", self.p("kma"), "--out", self.p(c))
        self.servers = {}
        self.start_servers(True)
        for u in ("alice", "bob"):
            run("kma", "add-user", "--dir", self.p("kma"), "--user", u, "--user-dir", self.p(u),
                "--public", self.url["public"], "--private", self.url["private"])
        run("--quiet", "pack", "--keys", self.p("alice"), "--user", "alice", "--phantom",
            str(phantom), "--layout", "per-voxel", "--out", self.p("v.3dcv"))
        run("upload", "--keys", self.p("alice"), "--public", self.url["public"], "--name",
            "head", "--allow", "bob", self.p("v.3dcv"))

    def scale_args(self, cloud):
        return ["--queue", self.nats[cloud], "--store", self.p(f"{cloud}-store"),
                "--rays-per-task", "64", "--task-lease-s", "600"]

    def start_servers(self, scaled, env=None):
        self.stop_servers()
        self.url = getattr(self, "url", {})
        for cloud in ("public", "private"):
            ready = self.p(f"{cloud}.url")
            if os.path.exists(ready):
                os.remove(ready)
            listen = self.url.get(cloud, "https://127.0.0.1:0")[len("https://"):]
            args = [EXE, "serve", cloud, "--dir", self.p(cloud), "--listen", listen,
                    "--ready-file", ready]
            if cloud == "private":
                args += ["--public", self.url["public"]]
            if scaled:
                args += self.scale_args(cloud)
            self.servers[cloud] = subprocess.Popen(
                args, stdout=subprocess.DEVNULL, stderr=open(self.p(f"{cloud}.log"), "a"),
                env=env)
            while not os.path.exists(ready):
                time.sleep(0.05)
            time.sleep(0.05)
            self.url[cloud] = open(ready).read().strip()

    def stop_servers(self):
        for cloud in ("private", "public"):
            s = self.servers.pop(cloud, None) if hasattr(self, "servers") else None
            if s:
                s.terminate()
                s.wait()

    def workers(self, cloud, n):
        out = []
        for i in range(n):
            args = [EXE, "worker", cloud, "--threads", "1", *self.scale_args(cloud)]
            if cloud == "public":
                args += ["--dir", self.p("public"), "--cache", self.p(f"cache-{i}")]
            out.append(subprocess.Popen(args, stdout=subprocess.DEVNULL,
                                        stderr=open(self.p(f"worker-{cloud}-{i}.log"), "a")))
        return out

    def view(self, image, env=None):
        return subprocess.Popen(
            [EXE, "--quiet", "--force", "view", "--keys", self.p("bob"), "--public",
             self.url["public"], "--private", self.url["private"], "--volume", "head",
             "--width", str(image), "--height", str(image), "--out", self.p("bob.png")],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)

    def close(self):
        self.stop_servers()
        for p in self.procs:
            p.terminate()
            p.wait()


def stop(ps):
    for p in ps:
        p.terminate()
    for p in ps:
        p.wait()


def scaled_run(d, n, image):
    after = time.time()
    pub = d.workers("public", n)
    v = d.view(image)
    accepted = wait_line(d.p("public.log"), r"render status=202", after)
    rendered = wait_line(d.p("public.log"), r"rendered job=", after)
    stop(pub)
    start = time.time()
    priv = d.workers("private", n)
    finished = wait_line(d.p("private.log"), r"finished job=", after)
    _, err = v.communicate()
    stop(priv)
    if v.returncode != 0:
        sys.exit(f"the view failed: {err}")
    return rendered - accepted, finished - start


def single_run(d, image):
    """The servers alone, one thread each: the public cloud's render and
    the private cloud's finish overlap (streaming), so only their whole
    is timed, with the public cloud's render from its log."""
    after = time.time()
    env = dict(os.environ, RAYON_NUM_THREADS="1")
    v = d.view(image, env)
    accepted = wait_line(d.p("public.log"), r"render status=202", after)
    rendered = wait_line(d.p("public.log"), r"rendered job=", after)
    finished = wait_line(d.p("private.log"), r"finished job=", after)
    _, err = v.communicate()
    if v.returncode != 0:
        sys.exit(f"the view failed: {err}")
    return rendered - accepted, finished - accepted


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--phantom", type=int, default=24)
    ap.add_argument("--image", type=int, default=48)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if not os.path.exists(EXE):
        sys.exit("build it first: cargo build --release -p crypt3d-cli")
    if shutil.which("nats-server") is None:
        subprocess.run(["bash", os.path.join(ROOT, "scripts", "start-nats.sh")],
                       check=True, capture_output=True)
    root = tempfile.mkdtemp(prefix="crypt3d-scale-")
    d = Deployment(root, a.phantom)
    rows = []
    try:
        counts = [int(x) for x in a.workers.split(",")]
        for rep in range(a.reps):
            for n in counts:
                pub, priv = scaled_run(d, n, a.image)
                rows.append({"workers": n, "rep": rep, "public_s": pub, "private_s": priv})
        d.start_servers(False, dict(os.environ, RAYON_NUM_THREADS="1"))
        for rep in range(a.reps):
            pub, whole = single_run(d, a.image)
            rows.append({"workers": 0, "rep": rep, "public_s": pub, "whole_s": whole})
    finally:
        d.close()
        shutil.rmtree(root, ignore_errors=True)
    if a.json:
        for r in rows:
            print(json.dumps(r))
    med = lambda n, k: statistics.median(r[k] for r in rows if r["workers"] == n)
    one = med(counts[0], "public_s"), med(counts[0], "private_s")
    print(f"phantom {a.phantom}³, per-voxel, 1024-bit, {a.image}² view; medians of {a.reps}")
    print("workers  public s  speed-up  private s  speed-up")
    for n in counts:
        p, q = med(n, "public_s"), med(n, "private_s")
        print(f"{n:7d}  {p:8.2f}  {one[0] / p:8.2f}  {q:9.2f}  {one[1] / q:8.2f}")
    sp, sw = med(0, "public_s"), med(0, "whole_s")
    print(f"single process, one thread: public {sp:.2f} s, both clouds {sw:.2f} s")
    print(f"one worker against it: public {one[0] / sp:.3f}×, "
          f"public + private {(one[0] + one[1]) / sw:.3f}× the time")


if __name__ == "__main__":
    main()
