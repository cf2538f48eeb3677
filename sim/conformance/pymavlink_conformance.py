#!/usr/bin/env python3
"""Conformance of twinspect-sim against pymavlink, a ground station nobody on
this project wrote.

Starts the simulator binary, then with pymavlink: checks the heartbeat,
uploads a mission and downloads it back, has an unsupported item rejected
the way PX4 rejects it, arms, starts the mission (after MISSION_CURRENT
reports the new total, as PX4 requires), follows MISSION_CURRENT through
every waypoint, checks that every camera capture produced a file on disk,
and waits for the RTL landing and the disarm.

Usage: pymavlink_conformance.py PATH/TO/twinspect-sim
Prints one line per check and a closing 'N passed, N failed'.
"""

import math
import os
import re
import subprocess
import sys
import tempfile
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

mavlink = mavutil.mavlink
TIME_SCALE = 10.0
results = []


def check(name, ok, detail=""):
    results.append(ok)
    print(("ok   " if ok else "FAIL ") + name + (f" ({detail})" if detail else ""), flush=True)
    return ok


def start_sim(binary, image_dir):
    proc = subprocess.Popen(
        [binary, "--link", "udpin:127.0.0.1:0", "--time-scale", str(TIME_SCALE), "--image-dir", image_dir, "--scene", "tower"] + sys.argv[2:],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 30
    while time.time() < deadline:
        line = proc.stderr.readline()
        m = re.search(r"vehicle on (127\.0\.0\.1:\d+)", line)
        if m:
            threading.Thread(target=lambda: [sys.stderr.write("sim: " + l) for l in proc.stderr], daemon=True).start()
            return proc, m.group(1)
    proc.kill()
    raise SystemExit("simulator did not report its address")


def heartbeats(conn, stop):
    while not stop.is_set():
        conn.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
        time.sleep(0.5)


def wait(conn, types, timeout, condition=lambda m: True):
    deadline = time.time() + timeout
    while time.time() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.2)
        if m is not None and condition(m):
            return m
    return None


def upload(conn, items):
    conn.mav.mission_count_send(1, 1, len(items), mavlink.MAV_MISSION_TYPE_MISSION)
    while True:
        m = wait(conn, ["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"], 5)
        if m is None:
            return None
        if m.get_type() == "MISSION_ACK":
            return m.type
        seq = m.seq
        cmd, frame, p, lat, lon, alt = items[seq]
        conn.mav.mission_item_int_send(1, 1, seq, frame, cmd, 0, 1, p[0], p[1], p[2], p[3],
                                       int(round(lat * 1e7)), int(round(lon * 1e7)), alt,
                                       mavlink.MAV_MISSION_TYPE_MISSION)


def download(conn):
    conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
    count = wait(conn, "MISSION_COUNT", 5)
    if count is None:
        return None
    got = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(1, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)
        item = wait(conn, "MISSION_ITEM_INT", 3, lambda m, s=seq: m.seq == s)
        if item is None:
            return None
        got.append(item)
    conn.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION)
    return got


def command(conn, cmd, *params):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    ack = wait(conn, "COMMAND_ACK", 5, lambda m: m.command == cmd and m.result != mavlink.MAV_RESULT_IN_PROGRESS)
    return None if ack is None else ack.result


def offset(home, east_m, north_m):
    lat = home[0] + north_m / 111_195.0
    lon = home[1] + east_m / (111_195.0 * math.cos(math.radians(home[0])))
    return lat, lon


def main():
    binary = sys.argv[1]
    image_dir = tempfile.mkdtemp(prefix="conformance-images-")
    proc, address = start_sim(binary, image_dir)
    conn = mavutil.mavlink_connection(f"udpout:{address}", source_system=255, source_component=190, dialect="ardupilotmega")
    stop = threading.Event()
    threading.Thread(target=heartbeats, args=(conn, stop), daemon=True).start()
    try:
        hb = wait(conn, "HEARTBEAT", 10, lambda m: m.get_srcComponent() == 1)
        check("heartbeat from a PX4 quadrotor", hb is not None and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
              and hb.type == mavlink.MAV_TYPE_QUADROTOR)
        home_msg = None
        conn.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        home_msg = wait(conn, "HOME_POSITION", 5)
        check("home position on request", home_msg is not None)
        home = (home_msg.latitude / 1e7, home_msg.longitude / 1e7)

        bad = [(mavlink.MAV_CMD_NAV_LOITER_TURNS, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, (2, 0, 10, 0), home[0], home[1], 15.0)]
        check("NAV_LOITER_TURNS is refused like PX4 (MAV_MISSION_UNSUPPORTED)", upload(conn, bad) == mavlink.MAV_MISSION_UNSUPPORTED)

        rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        mis = mavlink.MAV_FRAME_MISSION
        items = [(mavlink.MAV_CMD_NAV_TAKEOFF, rel, (0, 0, 0, float("nan")), home[0], home[1], 6.0)]
        # The simulator starts 15 m south of the scene origin: look at the tower.
        tower = (0.0, 15.0)
        corners = [(0, 25), (15, 25), (15, 10)]
        for k, (e, n) in enumerate(corners):
            lat, lon = offset(home, e, n)
            yaw = math.degrees(math.atan2(tower[0] - e, tower[1] - n)) % 360
            items.append((mavlink.MAV_CMD_NAV_WAYPOINT, rel, (0, 1.0, 0, yaw), lat, lon, 6.0))
            items.append((mavlink.MAV_CMD_IMAGE_START_CAPTURE, mis, (0, 0, 1, k + 1), 0, 0, 0.0))
        items.append((mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mis, (0, 0, 0, 0), 0, 0, 0.0))
        check("mission upload accepted", upload(conn, items) == mavlink.MAV_MISSION_ACCEPTED)
        back = download(conn)
        same = back is not None and len(back) == len(items) and all(
            b.command == i[0] and abs(b.x - round(i[3] * 1e7)) <= 1 and abs(b.y - round(i[4] * 1e7)) <= 1
            for b, i in zip(back, items))
        check("mission download matches the upload", same)

        check("arm", command(conn, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED)
        ready = wait(conn, "MISSION_CURRENT", 10, lambda m: m.total == len(items))
        check("MISSION_CURRENT reports the new total", ready is not None)
        check("MISSION_START accepted", command(conn, mavlink.MAV_CMD_MISSION_START, 0, 0) == mavlink.MAV_RESULT_ACCEPTED)

        seen, captures, landed = [], [], False
        deadline = time.time() + 120 / TIME_SCALE * 3
        while time.time() < deadline:
            m = wait(conn, ["MISSION_CURRENT", "CAMERA_IMAGE_CAPTURED", "HEARTBEAT"], 1)
            if m is None:
                continue
            t = m.get_type()
            if t == "MISSION_CURRENT" and (not seen or seen[-1] != m.seq):
                seen.append(m.seq)
            elif t == "CAMERA_IMAGE_CAPTURED":
                captures.append(m)
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1 and seen and seen[-1] == len(items) - 1 \
                    and not (m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED):
                landed = True
                break
        # Renders may still be finishing when the vehicle lands.
        while len(captures) < len(corners):
            m = wait(conn, "CAMERA_IMAGE_CAPTURED", 5)
            if m is None:
                break
            captures.append(m)
        waypoint_seqs = [s for s, it in enumerate(items) if it[0] == mavlink.MAV_CMD_NAV_WAYPOINT]
        check("MISSION_CURRENT passes through every waypoint in order",
              all(s in seen for s in waypoint_seqs) and seen == sorted(seen), str(seen))
        files = [c.file_url.replace("file://", "") for c in captures if c.capture_result == 1]
        check("one CAMERA_IMAGE_CAPTURED per capture item", len(captures) == len(corners), f"{len(captures)} of {len(corners)}")
        check("every capture has an image file on disk", len(files) == len(corners) and all(os.path.getsize(f) > 0 for f in files))
        check("RTL landed and disarmed", landed)
    finally:
        stop.set()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
    passed = sum(1 for r in results if r)
    print(f"{passed} passed, {len(results) - passed} failed")
    return 0 if all(results) else 1


if __name__ == "__main__":
    sys.exit(main())
