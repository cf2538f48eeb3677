#!/usr/bin/env python3
"""Side by side: `twinspect compare` and Open3D's equivalent pipeline on the
same pairs, on the same cores.

Run through benches/compare-vs-open3d.sh, which builds the release binary,
generates the pairs (cargo bench --bench compare -- --generate-only) and
creates the virtual environment with Open3D. This file has three modes:

  compare_open3d.py table BIN DATA_DIR CASE...   run both sides per case, print the table
  compare_open3d.py open3d CASE_DIR OUT_JSON     Open3D's pipeline on one case (a child process)
  compare_open3d.py bunny BIN SHARED_DIR         registration of two partial bunny scans, both sides

Each side runs in its own child process; its peak memory is that child's
maximum resident set size (os.wait4's rusage), its times are what it reports
(ours: report.json's timings_s; Open3D's: measured around each call).

Open3D's pipeline (the issue's "equivalent"): a coarse alignment from
centroids, principal axes and RMS radii over the 24 proper axis flips
(scored with evaluate_registration on voxel-downsampled clouds), then
point-to-point ICP with with_scaling=True, coarse to fine, a point-to-plane
refinement, compute_point_cloud_distance both ways at full resolution, a
fixed 3σ threshold on those distances and DBSCAN of the changed points of
each cloud (clusters under 20 points are dropped as noise).
"""

import json
import os
import sys
import tempfile
import time

import numpy as np


def rotation_error_deg(a, b):
    """Angle of a·bᵀ for two rotation matrices, degrees."""
    r = a @ b.T
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def split_similarity(m):
    """(rotation, translation, scale) of a 4×4 similarity."""
    a = np.asarray(m, dtype=float)[:3, :3]
    scale = float(np.cbrt(np.linalg.det(a)))
    return a / scale, np.asarray(m, dtype=float)[:3, 3], scale


def transform_errors(found, truth, at):
    """Rotation (°), translation (m) and relative scale errors of two 4×4 similarities
    (reference_from_current); the translation error is where `at` (a point of the current frame,
    the structure's centre) lands, so it does not grow with the distance to the frame's origin
    (UTM coordinates)."""
    rf, _, sf = split_similarity(found)
    rt, _, st = split_similarity(truth)
    x = np.append(np.asarray(at, dtype=float), 1.0)
    moved = (np.asarray(found) @ x)[:3] - (np.asarray(truth) @ x)[:3]
    return rotation_error_deg(rf, rt), float(np.linalg.norm(moved)), abs(sf / st - 1.0)


def read_labels(path):
    return np.loadtxt(path, dtype=np.uint8).astype(bool)


def point_metrics(pred_ref, pred_cur, truth_ref, truth_cur):
    pred = np.concatenate([pred_ref, pred_cur])
    truth = np.concatenate([truth_ref, truth_cur])
    tp = int(np.sum(pred & truth))
    fp = int(np.sum(pred & ~truth))
    fn = int(np.sum(~pred & truth))
    precision = tp / (tp + fp) if tp + fp else 1.0
    recall = tp / (tp + fn) if tp + fn else 1.0
    return precision, recall


def measured(argv, env=None):
    """Runs argv as a child and returns (exit code, peak RSS MiB, wall s, stdout, stderr, CPU s).
    The peak is the child's own maximum resident set size and CPU its user + system time, from
    os.wait4 (on a shared machine CPU time is steadier than wall time)."""
    with tempfile.TemporaryDirectory() as tmp:
        out_path, err_path = os.path.join(tmp, "out"), os.path.join(tmp, "err")
        started = time.perf_counter()
        pid = os.posix_spawnp(argv[0], argv, env if env is not None else os.environ, file_actions=[
            (os.POSIX_SPAWN_OPEN, 1, out_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644),
            (os.POSIX_SPAWN_OPEN, 2, err_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)])
        _, status, usage = os.wait4(pid, 0)
        wall = time.perf_counter() - started
        with open(out_path) as f:
            out = f.read()
        with open(err_path) as f:
            err = f.read()
    cpu = usage.ru_utime + usage.ru_stime
    return os.waitstatus_to_exitcode(status), usage.ru_maxrss / 1024.0, wall, out, err, cpu


# ---------------------------------------------------------------- Open3D side

def open3d_pipeline(case_dir, out_json):
    import open3d as o3d

    times = {}
    t0 = time.perf_counter()
    reference = o3d.io.read_point_cloud(os.path.join(case_dir, "reference.ply"))
    current = o3d.io.read_point_cloud(os.path.join(case_dir, "current.ply"))
    times["read"] = time.perf_counter() - t0
    with open(os.path.join(case_dir, "truth.json")) as f:
        truth = json.load(f)
    ref_pts = np.asarray(reference.points)
    cur_pts = np.asarray(current.points)
    diagonal = float(np.linalg.norm(ref_pts.max(0) - ref_pts.min(0)))

    # Coarse: centroids, principal axes, RMS radii; the 24 proper axis flips scored on downsampled clouds.
    t0 = time.perf_counter()
    voxel = diagonal / 40.0

    def pca(points):
        c = points.mean(0)
        w, v = np.linalg.eigh(np.cov((points - c).T))
        order = np.argsort(w)[::-1]
        v = v[:, order]
        if np.linalg.det(v) < 0:
            v[:, 2] = -v[:, 2]
        return c, v, w[order]

    c_ref, a_ref, w_ref = pca(ref_pts[:: max(1, len(ref_pts) // 200000)])
    c_cur, a_cur, w_cur = pca(cur_pts[:: max(1, len(cur_pts) // 200000)])
    with_scaling = truth.get("scale", 1.0) != 1.0
    scale0 = float(np.sqrt(w_ref.sum() / w_cur.sum())) if with_scaling else 1.0
    ref_down = reference.voxel_down_sample(voxel)
    cur_down = current.voxel_down_sample(voxel / scale0)
    best = None
    for perm in [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)]:
        for signs in range(8):
            m = np.zeros((3, 3))
            for row, col in enumerate(perm):
                m[row, col] = -1.0 if signs & (1 << row) else 1.0
            if np.linalg.det(m) < 0:
                continue
            r = a_ref @ m @ a_cur.T
            t = np.eye(4)
            t[:3, :3] = scale0 * r
            t[:3, 3] = c_ref - scale0 * r @ c_cur
            ev = o3d.pipelines.registration.evaluate_registration(cur_down, ref_down, 2 * voxel, t)
            score = ev.fitness - ev.inlier_rmse / (2 * voxel) * 0.1
            if best is None or score > best[0]:
                best = (score, t)
    init = best[1]
    times["coarse"] = time.perf_counter() - t0

    # Point-to-point ICP with scaling, coarse to fine, then point-to-plane.
    t0 = time.perf_counter()
    reg = o3d.pipelines.registration
    transform = init
    for level_voxel, distance, iterations in [(diagonal / 30.0, diagonal / 15.0, 30),
                                              (diagonal / 80.0, diagonal / 40.0, 30),
                                              (diagonal / 200.0, diagonal / 100.0, 30)]:
        src = current.voxel_down_sample(level_voxel / transform_scale(transform))
        dst = reference.voxel_down_sample(level_voxel)
        result = reg.registration_icp(src, dst, distance, transform,
                                      reg.TransformationEstimationPointToPoint(with_scaling=with_scaling),
                                      reg.ICPConvergenceCriteria(max_iteration=iterations))
        transform = result.transformation
    times["icp_point_to_point"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fine = diagonal / 200.0
    src = current.voxel_down_sample(fine / transform_scale(transform))
    dst = reference.voxel_down_sample(fine)
    dst.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=3 * fine, max_nn=30))
    result = reg.registration_icp(src, dst, 2 * fine, transform, reg.TransformationEstimationPointToPlane(),
                                  reg.ICPConvergenceCriteria(max_iteration=30))
    transform = result.transformation
    times["icp_point_to_plane"] = time.perf_counter() - t0
    times["register"] = times["coarse"] + times["icp_point_to_point"] + times["icp_point_to_plane"]

    # Distances both ways at full resolution.
    t0 = time.perf_counter()
    aligned = o3d.geometry.PointCloud(current)
    aligned.transform(transform)
    d_ref = np.asarray(reference.compute_point_cloud_distance(aligned))
    d_cur = np.asarray(aligned.compute_point_cloud_distance(reference))
    times["distance"] = time.perf_counter() - t0

    # Fixed 3σ threshold; DBSCAN of each cloud's changed points.
    t0 = time.perf_counter()
    sigma = truth.get("noise_sigma_m") or float(result.inlier_rmse)
    threshold = 3.0 * sigma
    spacing = float(np.median(np.asarray(reference.compute_nearest_neighbor_distance())))
    eps = 4.0 * spacing

    def clustered(cloud, distances):
        over = distances > threshold
        changed = np.zeros(len(distances), dtype=bool)
        idx = np.nonzero(over)[0]
        if len(idx) == 0:
            return changed, 0
        sub = cloud.select_by_index(idx)
        labels = np.asarray(sub.cluster_dbscan(eps=eps, min_points=4))
        kept = 0
        for label in np.unique(labels[labels >= 0]):
            members = labels == label
            if members.sum() >= 20:
                changed[idx[members]] = True
                kept += 1
        return changed, kept

    changed_ref, clusters_ref = clustered(reference, d_ref)
    changed_cur, clusters_cur = clustered(aligned, d_cur)
    times["cluster"] = time.perf_counter() - t0
    times["compare"] = times["distance"] + times["cluster"]

    out = {"reference_from_current": np.asarray(transform).tolist(), "times_s": times,
           "threshold_m": threshold, "clusters": clusters_ref + clusters_cur}
    truth_ref_path = os.path.join(case_dir, "truth_reference.txt")
    if os.path.exists(truth_ref_path):
        out["precision"], out["recall"] = point_metrics(changed_ref, changed_cur, read_labels(truth_ref_path),
                                                        read_labels(os.path.join(case_dir, "truth_current.txt")))
    with open(out_json, "w") as f:
        json.dump(out, f)


def transform_scale(t):
    return float(np.cbrt(np.linalg.det(np.asarray(t)[:3, :3])))


# ---------------------------------------------------------------- the table

def ours(binary, case_dir, out_dir, extra=()):
    argv = [binary, "-q", "compare", os.path.join(case_dir, "reference.ply"), os.path.join(case_dir, "current.ply"),
            "--out", out_dir, "--truth-reference", os.path.join(case_dir, "truth_reference.txt"),
            "--truth-current", os.path.join(case_dir, "truth_current.txt"), *extra]
    code, rss, wall, out, err, cpu = measured(argv)
    if code != 0:
        raise SystemExit(f"twinspect compare failed on {case_dir}:\n{err}")
    with open(os.path.join(out_dir, "report.json")) as f:
        report = json.load(f)
    return report, rss, wall, cpu


def row(name, times, total, cpu, rss, errors, precision, recall):
    rot, trans, scale = errors
    return (f"{name:<20} {times.get('read', 0):>6.2f} {times['register']:>8.2f} {times['compare']:>8.2f} "
            f"{total:>8.2f} {cpu:>8.2f} {rss:>9.0f} {rot:>8.4f} {trans:>9.4f} {scale * 100:>8.4f} "
            f"{precision:>6.3f} {recall:>6.3f}")


HEADER = (f"{'pipeline':<20} {'read':>6} {'register':>8} {'compare':>8} {'total':>8} {'CPU (s)':>8} {'peak MiB':>9} "
          f"{'rot (°)':>8} {'trans (m)':>9} {'scale %':>8} {'prec':>6} {'recall':>6}")


def table(binary, data_dir, cases):
    here = os.path.dirname(os.path.abspath(__file__))
    for case in cases:
        case_dir = os.path.join(data_dir, case)
        with open(os.path.join(case_dir, "truth.json")) as f:
            truth = json.load(f)
        truth_rfc = np.linalg.inv(np.asarray(truth["current_from_reference"]))
        import open3d as o3d
        centre = np.asarray(o3d.io.read_point_cloud(os.path.join(case_dir, "current.ply")).points).mean(0)
        extra = ("--no-scale",) if truth["scale"] == 1.0 else ()
        report, rss, wall, cpu = ours(binary, case_dir, os.path.join(case_dir, "ours"), extra)
        t = report["timings_s"]
        ours_times = {"read": t["read"], "register": t["register"], "compare": t["compare"]}
        ours_total = t["register"] + t["compare"]
        m = report.get("metrics") or {"points": {"precision": float("nan"), "recall": float("nan")}}
        ours_errors = transform_errors(report["alignment"]["reference_from_current"], truth_rfc, centre)

        o3d_json = os.path.join(case_dir, "open3d.json")
        code, o3d_rss, o3d_wall, out, err, o3d_cpu = measured(
            [sys.executable, os.path.join(here, "compare_open3d.py"), "open3d", case_dir, o3d_json])
        if code != 0:
            raise SystemExit(f"Open3D pipeline failed on {case_dir}:\n{err}")
        with open(o3d_json) as f:
            o3d = json.load(f)
        o3d_total = o3d["times_s"]["register"] + o3d["times_s"]["compare"]
        o3d_errors = transform_errors(o3d["reference_from_current"], truth_rfc, centre)

        print(f"\n{case}: seconds; total = register + compare (reading excluded); CPU = the whole child "
              f"process, all threads, start-up and I/O included; peak = its max RSS; "
              f"wall incl. start-up and report: ours {wall:.2f} s, Open3D {o3d_wall:.2f} s")
        print(HEADER)
        print(row("twinspect", ours_times, ours_total, cpu, rss, ours_errors, m["points"]["precision"],
                  m["points"]["recall"]))
        print(row("open3d " + o3d_version(), o3d["times_s"], o3d_total, o3d_cpu, o3d_rss, o3d_errors,
                  o3d.get("precision", float("nan")), o3d.get("recall", float("nan"))))
        ot = o3d["times_s"]
        print(f"  open3d stages: coarse {ot['coarse']:.2f} s, point-to-point ICP {ot['icp_point_to_point']:.2f} s, "
              f"point-to-plane {ot['icp_point_to_plane']:.2f} s, distances {ot['distance']:.2f} s, "
              f"threshold+DBSCAN {ot['cluster']:.2f} s (threshold {o3d['threshold_m']:.3f} m, {o3d['clusters']} clusters)")
        print(f"  speed-up end to end: {o3d_total / ours_total:.2f}× wall, {o3d_cpu / cpu:.2f}× CPU")
        kinds = sorted(d["kind"] for d in report["defects"])
        print(f"  twinspect defects: {', '.join(kinds) or 'none'}; threshold {report['threshold']['normal_m']:.3f} m")
        if "removed_center" in truth:
            c = np.asarray(truth["removed_center"])
            d = report["defects"]
            one = (len(d) == 1 and d[0]["kind"] == "missing"
                   and np.linalg.norm(np.asarray(d[0]["centroid_m"]) - c) < truth["removed_radius_m"])
            print(f"  removed region is the one defect (twinspect): {'yes' if one else 'no'} ({len(d)} defects)")


_VERSION = None


def o3d_version():
    global _VERSION
    if _VERSION is None:
        try:
            from importlib.metadata import version
            _VERSION = version("open3d-cpu")
        except Exception:
            try:
                from importlib.metadata import version
                _VERSION = version("open3d")
            except Exception:
                _VERSION = "?"
    return _VERSION


# ---------------------------------------------------------------- bunny

def bunny(binary, shared):
    import open3d as o3d
    scans = os.path.join(shared, "pcl-bunny-scans")
    a, b = os.path.join(scans, "bun0.pcd"), os.path.join(scans, "bun4.pcd")
    if not (os.path.exists(a) and os.path.exists(b)):
        print(f"bunny: {scans} not found, skipped")
        return
    out_dir = os.path.join(os.environ.get("BENCH_DATA", "/tmp"), "bunny-ours")
    code, rss, wall, out, err, cpu = measured([binary, "-q", "compare", a, b, "--out", out_dir, "--no-scale"])
    print("\nbunny bun4 → bun0 (two partial scans, rigid):")
    if code == 0:
        with open(os.path.join(out_dir, "report.json")) as f:
            al = json.load(f)["alignment"]
        print(f"  twinspect: RMSE {al['rmse_m']:.5f} m, inliers {al['inlier_fraction'] * 100:.1f} %, "
              f"{al['iterations']} iterations, converged {al['converged']}, wall {wall:.2f} s")
    else:
        print(f"  twinspect: failed: {err.strip().splitlines()[-1] if err.strip() else code}")
    source, target = o3d.io.read_point_cloud(b), o3d.io.read_point_cloud(a)
    t0 = time.perf_counter()
    pts = np.asarray(target.points)
    distance = 0.05 * float(np.linalg.norm(pts.max(0) - pts.min(0)))
    result = o3d.pipelines.registration.registration_icp(
        source, target, distance, np.eye(4), o3d.pipelines.registration.TransformationEstimationPointToPoint())
    print(f"  open3d point-to-point ICP from identity (max distance {distance:.4f} m): fitness "
          f"{result.fitness * 100:.1f} %, inlier RMSE {result.inlier_rmse:.5f} m, {time.perf_counter() - t0:.3f} s")


def main():
    mode = sys.argv[1] if len(sys.argv) > 1 else ""
    if mode == "open3d":
        open3d_pipeline(sys.argv[2], sys.argv[3])
    elif mode == "table":
        table(sys.argv[2], sys.argv[3], sys.argv[4:])
    elif mode == "bunny":
        bunny(sys.argv[2], sys.argv[3])
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main()
