#!/usr/bin/env python3
"""CPU use of twinspect-sim while it streams telemetry at PX4's companion
rates, and the speed-up a flight gets from --time-scale.

Usage: stream_cpu.py PATH/TO/twinspect-sim   (build it with --release)

For each time scale: starts the simulator, heartbeats as a ground station,
counts the messages it receives for 10 s, and reads the simulator's CPU time
from /proc. Then flies the same short mission at time scale 1 and 10 and
compares the wall-clock durations. Prints a table; needs pymavlink.
"""

import math
import os
import re
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


def start(binary, scale):
    proc = subprocess.Popen([binary, "--link", "udpin:127.0.0.1:0", "--time-scale", str(scale)],
                            stderr=subprocess.PIPE, text=True)
    while True:
        line = proc.stderr.readline()
        m = re.search(r"vehicle on (127\.0\.0\.1:\d+)", line)
        if m:
            threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
            conn = mavutil.mavlink_connection(f"udpout:{m.group(1)}", source_system=255, source_component=190)
            return proc, conn
        if proc.poll() is not None:
            raise SystemExit("simulator exited")


def cpu_seconds(pid):
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS


def heartbeat(conn):
    conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)


def streaming(binary, scale, seconds=10.0):
    proc, conn = start(binary, scale)
    heartbeat(conn)
    conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    count, started, cpu0 = 0, time.time(), cpu_seconds(proc.pid)
    next_hb = started
    while time.time() - started < seconds:
        if time.time() >= next_hb:
            heartbeat(conn)
            next_hb += 1.0
        if conn.recv_match(blocking=True, timeout=0.1) is not None:
            count += 1
    elapsed = time.time() - started
    cpu = cpu_seconds(proc.pid) - cpu0
    rss_kb = int(re.search(r"VmRSS:\s+(\d+)", open(f"/proc/{proc.pid}/status").read()).group(1))
    proc.terminate()
    proc.wait()
    return count / elapsed, 100.0 * cpu / elapsed, rss_kb / 1024.0


def fly(binary, scale):
    proc, conn = start(binary, scale)
    heartbeat(conn)
    home = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
    lat0, lon0 = home.lat / 1e7, home.lon / 1e7
    rel, mis = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_MISSION
    items = [(mavlink.MAV_CMD_NAV_TAKEOFF, rel, lat0, lon0, 10.0)]
    for e, n in [(30, 0), (30, 30), (0, 30)]:
        items.append((mavlink.MAV_CMD_NAV_WAYPOINT, rel, lat0 + n / 111195.0, lon0 + e / (111195.0 * math.cos(math.radians(lat0))), 10.0))
    items.append((mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mis, 0, 0, 0.0))
    conn.mav.mission_count_send(1, 1, len(items), 0)
    while True:
        m = conn.recv_match(type=["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=5)
        if m.get_type() == "MISSION_ACK":
            break
        cmd, frame, lat, lon, alt = items[m.seq]
        conn.mav.mission_item_int_send(1, 1, m.seq, frame, cmd, 0, 1, 0, 0, 0, float("nan"), int(lat * 1e7), int(lon * 1e7), alt, 0)
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    conn.recv_match(type="MISSION_CURRENT", blocking=True, timeout=10, condition=f"MISSION_CURRENT.total=={len(items)}")
    started = time.time()
    conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0)
    next_hb = started
    while True:
        if time.time() >= next_hb:
            heartbeat(conn)
            next_hb += 0.5
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if m is not None and m.get_srcComponent() == 1 and time.time() - started > 1.0 \
                and not (m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED):
            break
    elapsed = time.time() - started
    proc.terminate()
    proc.wait()
    return elapsed


def main():
    binary = sys.argv[1]
    print(f"{'time scale':>10} {'messages/s':>11} {'CPU % of one core':>18} {'RSS MB':>7}")
    for scale in (1.0, 10.0):
        rate, cpu, rss = streaming(binary, scale)
        print(f"{scale:>10.0f} {rate:>11.0f} {cpu:>18.1f} {rss:>7.1f}")
    slow = fly(binary, 1.0)
    fast = fly(binary, 10.0)
    print(f"mission flight: {slow:.1f} s at time scale 1, {fast:.1f} s at time scale 10 (speed-up {slow / fast:.1f}x)")


if __name__ == "__main__":
    main()
