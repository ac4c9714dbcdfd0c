"""The compiled per-pixel pass of ``fused.py`` (imported on first use: importing numba takes ~0.5 s).

Each helper mirrors one numpy function of the reference path for a single
value (named in its docstring), NaN semantics included: numpy's maximum
and clip propagate NaN, fmax and nan_to_num do not.

How it is laid out for speed (SIMD across pixels): a row is processed in
chunks of :data:`CHUNK` pixels; each stage is a loop over the chunk (every
pixel) or over its pixels with specular signal (gathered first into arrays
of their own, so the loop is again over consecutive elements), one array
per quantity, and the few calls that do not vectorise (table reads,
arc cosine, sine and cosine) have loops of their own, so that LLVM turns the
arithmetic loops into 4-wide AVX2 code. No floating-point contraction
(fused multiply-add) is allowed: each value is then the IEEE result of the
source's operations in order, whatever LLVM vectorises, so rearranging the
loops cannot change a bit of a map (checked at each rearrangement against
the previous kernel, every map of every mode, equal to the bit).
"""

import math

import numba
import numpy as np

jit = numba.njit(nogil=True, cache=True, error_model="numpy")
#: the helpers are inlined where numba compiles the kernel (LLVM would keep some as calls)
helper = numba.njit(nogil=True, cache=True, error_model="numpy", inline="always")
nan = math.nan
#: Array indices computed in the kernel are unsigned: a signed index gets Python's negative-index wraparound
#: (a compare and a select per access), which numba cannot prove away for a computed offset.
u64 = np.uint64


@helper
def maximum(a, b):
    """np.maximum: NaN propagates."""
    if a != a or b != b:
        return nan
    return a if a >= b else b


@helper
def clip(x, lo, hi):
    """np.clip: NaN propagates."""
    if x != x:
        return x
    return lo if x < lo else (hi if x > hi else x)


@helper
def nan_to_num(x, big):
    """np.nan_to_num on float32 data: NaN -> 0, +-inf -> +-the float32 maximum."""
    if x != x:
        return 0.0
    if x == math.inf:
        return big
    if x == -math.inf:
        return -big
    return x


@helper
def locate_f(g0, inv, n, x, clamp):
    """lut._locate for one value: (cell, weight), the weight NaN outside the grid unless clamped; the cell as a
    float (np.floor rather than a conversion to an integer, which AVX2 cannot do four at a time), so that a loop
    of it vectorises."""
    top = n - 1
    f = (x - g0) * inv
    inside = clamp or ((f >= -1e-6) and (f <= top + 1e-6))
    if not (f >= 0.0):
        f = 0.0
    if f > top:
        f = float(top)
    i = min(np.floor(f), top - 1.0)
    return i, ((f - i) if inside else nan)


@helper
def locate(g0, inv, n, x, clamp):
    """:func:`locate_f` with the cell as an integer (for a pixel at a time)."""
    i, w = locate_f(g0, inv, n, x, clamp)
    return int(i), w


@helper
def interp_into(flat, nb, K, ia, wa, ib, wb, k0, count, out, row):
    """Channels k0 .. k0 + count of a table flattened as [(a * nb + b) * K + k], bilinear in float32 (as
    lut._interp2 computes it): out[:count, row]. Channel-major, so that the stages reading the values loop over
    consecutive pixels (a table read itself is a pixel at a time); ``row`` rather than a view out[:, row],
    whose reference count would be updated per pixel."""
    K_ = u64(K)
    b00 = (u64(ia) * u64(nb) + u64(ib)) * K_ + u64(k0)
    b01 = b00 + K_
    b10 = b00 + u64(nb) * K_
    b11 = b10 + K_
    wa32, wb32 = np.float32(wa), np.float32(wb)
    r = u64(row)
    for k in range(count):
        j = u64(k)
        lo = flat[b00 + j] + (flat[b01 + j] - flat[b00 + j]) * wb32
        hi = flat[b10 + j] + (flat[b11 + j] - flat[b10 + j]) * wb32
        out[j, r] = lo + (hi - lo) * wa32


@helper
def tangent_covariance(rx, ry, rz, mxx, myy, mzz, mxy, mxz, myz):
    """moments.lobe_covariance for one pixel: (sigma1^2, sigma2^2, e1)."""
    if abs(rx) < 0.8:
        fx, fy = 1.0, 0.0
    else:
        fx, fy = 0.0, 1.0
    # t1 = normalize(ref x r), t2 = r x t1
    ax, ay, az = fy * rz, -fx * rz, fx * ry - fy * rx
    inv = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax * inv, ay * inv, az * inv
    bx, by, bz = ry * az - rz * ay, rz * ax - rx * az, rx * ay - ry * ax
    m1x, m1y, m1z = mxx * ax + mxy * ay + mxz * az, mxy * ax + myy * ay + myz * az, mxz * ax + myz * ay + mzz * az
    m2x, m2y, m2z = mxx * bx + mxy * by + mxz * bz, mxy * bx + myy * by + myz * bz, mxz * bx + myz * by + mzz * bz
    a = ax * m1x + ay * m1y + az * m1z
    b = ax * m2x + ay * m2y + az * m2z
    c = bx * m2x + by * m2y + bz * m2z
    mean = (a + c) / 2
    rad = math.sqrt(((a - c) / 2) ** 2 + b * b)
    phi = 0.5 * math.atan2(2 * b, a - c)
    sp, cp = math.sin(phi), math.cos(phi)
    return mean - rad, mean + rad, -sp * ax + cp * bx, -sp * ay + cp * by, -sp * az + cp * bz


@helper
def channel_mean_chunk(a, y, x0, n, channels, out):
    """out[l] = the mean of a[y, x0 + l, :] for l < n, in float64, summed from 0.0 in channel order; one and
    three channels have their own loops so that they vectorise (a loop over an unknown channel count does not)."""
    y_, x0_ = u64(y), u64(x0)
    if channels == 1:
        for l in range(n):
            out[l] = 0.0 + a[y_, x0_ + u64(l), 0]
    elif channels == 3:
        for l in range(n):
            x = x0_ + u64(l)
            out[l] = (((0.0 + a[y_, x, 0]) + a[y_, x, 1]) + a[y_, x, 2]) / 3
    else:
        for l in range(n):
            acc = 0.0
            for c in range(channels):
                acc += a[y_, x0_ + u64(l), c]
            out[l] = acc / channels


#: Pixels per stage: a row is processed in chunks, each stage over the chunk's pixels before the next stage, so
#: that the stages' loops vectorise and a chunk's state stays in cache (128 and 512 measured slower).
CHUNK = 256


@jit
def kernel(spec, diff, r0, r1, width, view, rays, decode, idx, diff_read, i_full, sat, noise_k, modes, params, soft,
           tables, out2, out3, albedo_out, flags_out, valid_out):
    cells, members, shape_tab, diffuse_tab, aniso_tab, grids, f0, resolved_sigma = tables
    K = cells.shape[2]
    cells_flat = cells.reshape(-1)
    members_flat = members.reshape(-1)
    shape_flat = shape_tab.reshape(-1)
    diffuse_flat = diffuse_tab.reshape(-1)
    KM = members.shape[2] * members.shape[3]
    do_normals, do_rough, do_aniso, trace = modes[0] != 0, modes[1] != 0, modes[2] != 0, modes[3] != 0
    has_sat, has_noise, noise_map, nonlinear = modes[4] != 0, modes[5] != 0, modes[6] != 0, modes[7] != 0
    shape_iterations, hard, own_rays = modes[8], modes[9], modes[10] != 0
    min_conf, resid_limit, tail_margin, scale_m, scale_n, grazing_deg, noise_e, noise_floor = \
        params[0], params[1], params[2], params[3], params[4], params[5], params[6], params[7]
    tg0, tinv, tn, sg0, sinv, sn = grids[0], grids[1], int(grids[2]), grids[3], grids[4], int(grids[5])
    og0, oinv, on = grids[6], grids[7], int(grids[8])
    ag0, ainv, an, gg0, ginv, gn = grids[9], grids[10], int(grids[11]), grids[12], grids[13], int(grids[14])
    F = f0.shape[0]
    n_pat = len(spec)
    n_mom = decode.shape[0]
    cs = spec[0].shape[2]
    cd = diff[0].shape[2]
    ca = albedo_out.shape[2]
    big = 3.4028234663852886e38
    deg = 180.0 / math.pi
    a_spec, a_coeff, a_view, a_sigma, a_m, a_alpha, a_mu, a_tail, a_tailu, a_conf, a_s1, a_s2, a_m1, a_m2 = out2
    a_nspec, a_ndiff, a_tangent = out3
    i1, ix, iy, iz, iq0, iq1, iq2, iqm1, iqm2 = idx[0], idx[1], idx[2], idx[3], idx[4], idx[5], idx[6], idx[7], \
        idx[8]
    d_moments = np.array([i1, ix, iy, iz]) if ix >= 0 else np.array([i1])
    # A chunk's state, one array per quantity so that the stages' loops vectorise: indexed by the pixel's place
    # in the chunk (l) for what every pixel gets, by its place among the chunk's pixels with specular signal
    # (q, the pixel sel[q]) for the specular stages, which run over those pixels only.
    P = CHUNK
    flg = np.empty(P, np.int64)
    conf, nrel, irr, sfull = np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    nxd, nyd, nzd, th = np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    sel = np.empty(P, np.uint64)  # unsigned: see u64
    dpx, dpy, dpz, doa, dob = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    dbias = np.empty((4, P), np.float32)  # the diffuse normal's bias (3) and irradiance
    # per specular pixel
    sq, mxq, myq, mzq, nrq = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)  # m_1, m_x..z, noise
    vx_, vy_, vz_, rx_, ry_, rz_ = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    nxq, nyq, nzq, thq = np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    eq = np.empty((5, P))  # E[q0], E[q1], E[q2], E[q-1], E[q-2]
    nmu, cvr, am, rinv = np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    sg2, res, sg, gg, gno = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    lobe = np.empty((13, P))  # the shaped sigma's terms: q (3), a (3), b (3), |q|^2, k0, alpha_g, beta_g
    sdd, scc = np.empty(P), np.empty(P)
    cov = np.empty((5, P))  # sigma1^2, sigma2^2, e1 (trace method and anisotropic maps)
    tcell, tw, scell, sw = np.empty(P), np.empty(P), np.empty(P), np.empty(P)  # table cells and weights
    # the table reads, channel by channel (see interp_into)
    lk = np.empty((K, P), np.float32)  # the cells table (see fused.packed_tables)
    shp = np.empty((2, P), np.float32)  # the lobe shape table
    sh8 = np.empty((8, P), np.float32)  # the two Fresnel members' shifts either side of the pixel's
    itg, hF = np.empty((F, P)), np.empty((F, P))  # each member's lobe integral and residual
    kF = np.empty(P, np.int64)  # the first member at or below zero
    tail_, tailu_, shw, shu, mem = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    ct_, st_, cof, cfq = np.empty(P), np.empty(P), np.empty(P), np.empty(P)  # cos, sin theta; albedo coeff; conf
    flq = np.empty(P, np.int64)  # flags
    off_, moved = np.zeros(P, np.bool_), np.zeros(P, np.bool_)
    # the chunk's moments: the specular's, the diffuse's 1, x, y, z (all the estimate reads of it), the full
    # pattern's diffuse per channel (a chunk's, not a row's: a 4096-pixel row's would not stay in cache)
    momS, momD, mono, fullD = np.empty((n_mom, P)), np.empty((4, P)), np.empty(P), np.empty((P, ca))
    for y in range(r0, r1):
        vy0 = y - r0
        if own_rays:
            # geometry.pixel_rays without distortion, operation for operation: float64 to the ray, then float32
            vc = float(y) + 0.5
            rt0, rt1, rt2 = rays[0, 1] * vc + rays[0, 2], rays[1, 1] * vc + rays[1, 2], rays[2, 1] * vc + rays[2, 2]
        for x0 in range(0, width, P):
            n = min(P, width - x0)
            # --- the moments, pattern by pattern
            momS[:, :n] = 0.0
            momD[:, :n] = 0.0
            for j in range(n_pat):
                channel_mean_chunk(spec[j], y, x0, n, cs, mono)
                for i in range(n_mom):
                    k = decode[i, j]
                    if k != 0.0:
                        for l in range(n):
                            momS[i, l] += mono[l] * k
                b = diff[j]
                if diff_read[j]:  # (fused.diffuse_read: the second-order diffuse photographs are not read)
                    channel_mean_chunk(b, y, x0, n, cd, mono)
                    for i in range(len(d_moments)):
                        k = decode[d_moments[i], j]
                        if k != 0.0:
                            for l in range(n):
                                momD[i, l] += mono[l] * k
                if j == i_full:
                    k = decode[0, i_full]
                    for l in range(n):
                        x = u64(x0 + l)
                        for c in range(ca):
                            fullD[l, c] = b[u64(y), x, c] * k
            # --- signal, saturation, noise
            for l in range(n):
                x = u64(x0 + l)
                s_full = momS[i1, l]
                d1 = momD[0, l]
                a_spec[y, x] = s_full
                sfull[l] = s_full
                flags = 0
                no_signal = not (s_full > 0) and not (d1 > 0)
                if no_signal:
                    flags |= 2
                if has_sat and sat[y, x] != 0:
                    flags |= 1
                if nonlinear:
                    flags |= 128
                low = not (s_full > 0) and not no_signal
                noise_rel = nan
                if has_noise:
                    k = noise_k[y, x] if noise_map else noise_k[0, 0]
                    var = noise_floor
                    if noise_e > 0:
                        var += (maximum(d1 / 2, 0.0) * k + maximum(d1 / 2 + s_full, 0.0) * k) / noise_e
                    noise_rel = math.sqrt(var) / (abs(s_full) * k)
                    if noise_rel > 0.1:
                        low = True
                if low:
                    flags |= 4
                flg[l] = flags
                nrel[l] = noise_rel
                conf[l] = 1.0
                irr[l] = 1.0
            # Pixels with specular signal: the others have no reflection vector (E[w] = m_w / m_1 is NaN), so
            # every specular map is NaN there and is written so without computing it; the stages that call
            # functions (table reads, trigonometry) run over these pixels only.
            n_spec = 0
            for l in range(n):
                sel[n_spec] = l
                n_spec += 1 if sfull[l] > 0 else 0
            if do_normals:
                # --- reflection vector and view angle (the specular pixels' moments gathered first)
                for q in range(n_spec):
                    l = sel[q]
                    sq[q], mxq[q], myq[q], mzq[q] = momS[i1, l], momS[ix, l], momS[iy, l], momS[iz, l]
                if own_rays:
                    # the view vector (geometry.view_vectors) where it is needed only
                    for q in range(n_spec):
                        uc = float(u64(x0) + sel[q]) + 0.5
                        d0 = np.float32(rt0 + rays[0, 0] * uc)
                        d1 = np.float32(rt1 + rays[1, 0] * uc)
                        d2 = np.float32(rt2 + rays[2, 0] * uc)
                        inv32 = np.float32(1.0) / np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                        vx_[q], vy_[q], vz_[q] = -(d0 * inv32), -(d1 * inv32), -(d2 * inv32)
                else:
                    for q in range(n_spec):
                        x = u64(x0) + sel[q]
                        vx_[q], vy_[q], vz_[q] = view[vy0, x, 0], view[vy0, x, 1], view[vy0, x, 2]
                for q in range(n_spec):
                    s_full = sq[q]
                    inv1 = 1.0 / s_full if s_full > 0 else nan
                    mux, muy, muz = mxq[q] * inv1, myq[q] * inv1, mzq[q] * inv1
                    nm = math.sqrt(mux * mux + muy * muy + muz * muz)
                    inv = 1.0 / nm
                    rx, ry, rz = mux * inv, muy * inv, muz * inv
                    rx_[q], ry_[q], rz_[q] = rx, ry, rz
                    nmu[q], cvr[q] = nm, clip(vx_[q] * rx + vy_[q] * ry + vz_[q] * rz, -1.0, 1.0)
                    rinv[q] = inv1
                for q in range(n_spec):
                    cos_vr = cvr[q]
                    a_meas = math.acos(cos_vr) if cos_vr == cos_vr else nan
                    am[q], thq[q] = a_meas, a_meas * 0.5
                if do_rough:
                    n_eq = 5 if iqm1 >= 0 and iqm2 >= 0 else 3
                    for q in range(n_spec):
                        l = sel[q]
                        eq[0, q], eq[1, q], eq[2, q] = momS[iq0, l], momS[iq1, l], momS[iq2, l]
                        if n_eq == 5:
                            eq[3, q], eq[4, q] = momS[iqm1, l], momS[iqm2, l]
                    for k in range(n_eq):
                        for q in range(n_spec):
                            eq[k, q] = eq[k, q] * rinv[q]
                # --- the diffuse normal: the layout's bias removed (lut.diffuse_correct)
                for l in range(n):
                    px, py, pz = momD[1, l], momD[2, l], momD[3, l]
                    inv = 1.0 / math.sqrt(px * px + py * py + pz * pz)
                    px, py, pz = px * inv, py * inv, pz * inv
                    so = 1.0 / (abs(px) + abs(py) + abs(pz))
                    oa, ob = px * so, py * so
                    fold = pz < 0
                    oa, ob = (math.copysign(1 - abs(ob), oa) if fold else oa), \
                        (math.copysign(1 - abs(oa), ob) if fold else ob)
                    dpx[l], dpy[l], dpz[l], doa[l], dob[l] = px, py, pz, oa, ob
                for l in range(n):
                    ia, wa = locate_f(og0, oinv, on, doa[l], True)
                    ib, wb = locate_f(og0, oinv, on, dob[l], True)
                    interp_into(diffuse_flat, on, 4, int(ia), wa, int(ib), wb, 0, 4, dbias, l)
                for l in range(n):
                    x = u64(x0 + l)
                    nx, ny, nz = dpx[l] + dbias[0, l], dpy[l] + dbias[1, l], dpz[l] + dbias[2, l]
                    irr[l] = dbias[3, l]
                    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
                    a_ndiff[y, x, 0], a_ndiff[y, x, 1], a_ndiff[y, x, 2] = nx * inv, ny * inv, nz * inv
            if do_rough:
                ns = n_spec
                # --- sigma^2 as the tables define it (lut.estimate_sigma2), the tail statistic g
                if trace or do_aniso:
                    for q in range(ns):
                        q0, q2 = eq[0, q], eq[2, q]
                        mzz = (2 * q0 + 1) / 3
                        mxx, myy = (1 - mzz + 2 * q2) / 2, (1 - mzz - 2 * q2) / 2
                        s1, s2, e1x, e1y, e1z = tangent_covariance(rx_[q], ry_[q], rz_[q], mxx, myy, mzz, eq[4, q],
                                                                   eq[1, q], eq[3, q])
                        cov[0, q], cov[1, q], cov[2, q], cov[3, q], cov[4, q] = s1, s2, e1x, e1y, e1z
                if trace:
                    for q in range(ns):
                        sg2[q], res[q] = (cov[0, q] + cov[1, q]) / 2, nan
                else:
                    # moments.ShapedSigma: p in the plane of v and r, perpendicular to r; s = r x p
                    for q in range(ns):
                        rx, ry, rz = rx_[q], ry_[q], rz_[q]
                        vx, vy, vz = vx_[q], vy_[q], vz_[q]
                        dvr = vx * rx + vy * ry + vz * rz
                        ppx, ppy, ppz = vx - dvr * rx, vy - dvr * ry, vz - dvr * rz
                        inv = 1.0 / math.sqrt(ppx * ppx + ppy * ppy + ppz * ppz)
                        ppx, ppy, ppz = ppx * inv, ppy * inv, ppz * inv
                        ssx, ssy, ssz = ry * ppz - rz * ppy, rz * ppx - rx * ppz, rx * ppy - ry * ppx
                        q0, q1, q2 = (3 * rz * rz - 1) * 0.5, rx * rz, (rx * rx - ry * ry) * 0.5
                        a0 = (3 * ppz * ppz - 1) * 0.5 - (3 * ssz * ssz - 1) * 0.5
                        a1 = ppx * ppz - ssx * ssz
                        a2 = (ppx * ppx - ppy * ppy) * 0.5 - (ssx * ssx - ssy * ssy) * 0.5
                        b0 = 2 * (ppz * rz - (ppx * rx + ppy * ry) * 0.5)
                        b1 = 2 * ((ppx * rz + ppz * rx) * 0.5)
                        b2 = 2 * ((ppx * rx - ppy * ry) * 0.5)
                        qq = q0 * q0 + q1 * q1 + q2 * q2
                        iqq = 1.0 / qq
                        e0, e1, e2 = eq[0, q], eq[1, q], eq[2, q]
                        k0 = (e0 * q0 + e1 * q1 + e2 * q2) * iqq
                        lobe[0, q], lobe[1, q], lobe[2, q], lobe[9, q] = q0, q1, q2, qq
                        lobe[3, q], lobe[4, q], lobe[5, q], lobe[6, q], lobe[7, q], lobe[8, q] = a0, a1, a2, b0, b1, b2
                        lobe[10, q] = k0
                        lobe[11, q] = (a0 * q0 + a1 * q1 + a2 * q2) * iqq
                        lobe[12, q] = (b0 * q0 + b1 * q1 + b2 * q2) * iqq
                        sdd[q], scc[q] = 0.0, 0.0
                        sg2[q] = (1.0 - k0) / 3.0
                        tcell[q], tw[q] = locate_f(tg0, tinv, tn, thq[q], True)
                    for _ in range(shape_iterations):
                        for q in range(ns):
                            scell[q], sw[q] = locate_f(sg0, sinv, sn, math.sqrt(maximum(sg2[q], 0.0)), False)
                        for q in range(ns):
                            interp_into(shape_flat, sn, 2, int(tcell[q]), tw[q], int(scell[q]), sw[q], 0, 2, shp, q)
                        for q in range(ns):
                            dd, cc = nan_to_num(shp[0, q], big), nan_to_num(shp[1, q], big)
                            sdd[q], scc[q] = dd, cc
                            sg2[q] = (1.0 - (lobe[10, q] - dd * lobe[11, q] - cc * lobe[12, q])) / 3.0
                    for q in range(ns):
                        dd, cc = sdd[q], scc[q]
                        q0, q1, q2, qq = lobe[0, q], lobe[1, q], lobe[2, q], lobe[9, q]
                        f0_ = eq[0, q] - dd * lobe[3, q] - cc * lobe[6, q]
                        f1_ = eq[1, q] - dd * lobe[4, q] - cc * lobe[7, q]
                        f2_ = eq[2, q] - dd * lobe[5, q] - cc * lobe[8, q]
                        kk = (f0_ * q0 + f1_ * q1 + f2_ * q2) / qq
                        g0_, g1_, g2_ = f0_ - kk * q0, f1_ - kk * q1, f2_ - kk * q2
                        res[q] = math.sqrt((g0_ * g0_ + g1_ * g1_ + g2_ * g2_) / qq)
                for q in range(ns):
                    sigma2 = sg2[q]
                    nrq[q] = nrel[sel[q]]
                    sg[q] = math.sqrt(maximum(sigma2, 0.0))
                    gg[q] = (1.0 - nmu[q]) / maximum(sigma2, 1e-12)
                    gno[q] = 1.5 * nrq[q] / maximum(sigma2, 1e-12)
                    scell[q], sw[q] = locate_f(sg0, sinv, sn, sg[q], False)
                for lookup in range(2):
                    # look up, correct the mirror angle by the off-specular shift, look up again: where the first
                    # shift was 0 (most pixels: a shift within its uncertainty is not applied) the angle is the
                    # same to the bit, and so is all the second look-up would read, so its table reads are skipped
                    for q in range(ns):
                        tcell[q], tw[q] = locate_f(tg0, tinv, tn, thq[q], True)
                    for q in range(ns):
                        if lookup == 0 or moved[q]:
                            interp_into(cells_flat, sn, K, int(tcell[q]), tw[q], int(scell[q]), sw[q], 0, K, lk, q)
                    for q in range(ns):
                        tb, tgx, tsc = lk[2 * F, q], lk[2 * F + 1, q], lk[2 * F + 2, q]
                        gap = tgx - tb
                        tail = (gg[q] - tb) / gap if gap > 0.01 else nan
                        scatter = nan_to_num(tsc, big)
                        if has_noise:
                            scatter = math.sqrt(scatter * scatter + gno[q] * gno[q])
                        spread = scatter / maximum(gap, 0.01)
                        margin = tail_margin + 3 * spread
                        off_[q] = (tail < -margin) or (tail > 1 + margin)
                        w = clip((nan_to_num(tail, big) - 0.25) * 2.0, 0.0, 1.0)
                        shw[q] = w
                        tail_[q] = tail
                        tailu_[q] = spread if math.isfinite(tail) else nan
                    # estimate._fresnel_member: all F residuals, then the first member at or below zero found by
                    # selects (not an early exit: where it lies changes from pixel to pixel)
                    for j in range(F):
                        f0j = f0[j]
                        for q in range(ns):
                            itg[j, q] = (1 - shw[q]) * lk[j, q] + shw[q] * lk[F + j, q]
                            hj = sq[q] / itg[j, q] - f0j
                            hF[j, q] = hj if math.isfinite(hj) else math.inf  # outside a member's table: below it
                    kF[:ns] = F
                    for j in range(F - 1, -1, -1):
                        for q in range(ns):
                            kF[q] = j if hF[j, q] <= 0 else kF[q]
                    for q in range(ns):
                        k = kF[q]
                        lo = min(max(k - 1, 0), F - 2)
                        h0, h1 = hF[lo, q], hF[lo + 1, q]
                        t = h0 / (h0 - h1)
                        t = 0.0 if t != t else (0.0 if t < 0 else (1.0 if t > 1 else t))
                        c = float(np.float32(lo + t))  # float32, as the numpy path's member index
                        c = 0.0 if k == 0 else c
                        mem[q] = F - 1.0 if k == F else c  # in [0, F - 1]
                    for q in range(ns):
                        if lookup == 0 or moved[q]:
                            lo = min(max(int(mem[q]), 0), F - 2)
                            interp_into(members_flat, sn, KM, int(tcell[q]), tw[q], int(scell[q]), sw[q], lo * 4, 8,
                                        sh8, q)
                    for q in range(ns):
                        member = mem[q]
                        lo = min(max(int(member), 0), F - 2)
                        wm32 = np.float32(member - lo)
                        w = shw[q]
                        sh0 = sh8[0, q] + (sh8[4, q] - sh8[0, q]) * wm32
                        sh1 = sh8[1, q] + (sh8[5, q] - sh8[1, q]) * wm32
                        sh2 = sh8[2, q] + (sh8[6, q] - sh8[2, q]) * wm32
                        sh3 = sh8[3, q] + (sh8[7, q] - sh8[3, q]) * wm32
                        shift = (1 - w) * sh0 + w * sh2
                        shift_u = (1 - w) * sh1 + w * sh3
                        shu[q] = shift_u
                        cs_ = nan_to_num(shift, big)
                        us_ = nan_to_num(shift_u, big)
                        sgn = 1.0 if cs_ > 0 else (-1.0 if cs_ < 0 else 0.0)
                        applied = sgn * min(abs(cs_), 2 * max(abs(cs_) - us_, 0.0))
                        applied = 0.0 if off_[q] else applied
                        moved[q] = applied != 0 if lookup == 0 else moved[q]
                        thq[q] = clip((am[q] - applied) * 0.5, 0.0, math.pi / 2)
                # --- the normal, the maps read at the final view angle, flags and confidence
                for q in range(ns):
                    ct_[q], st_[q] = math.cos(thq[q]), math.sin(thq[q])
                for q in range(ns):
                    tcell[q], tw[q] = locate_f(tg0, tinv, tn, thq[q], True)
                    flq[q], cfq[q] = flg[sel[q]], conf[sel[q]]
                for q in range(ns):
                    vx, vy, vz = vx_[q], vy_[q], vz_[q]
                    rx, ry, rz = rx_[q], ry_[q], rz_[q]
                    cos_vr, sigma, sigma2 = cvr[q], sg[q], sg2[q]
                    noise_rel = nrq[q]
                    # n: v turned by theta_v towards r, in their plane (e2 undefined when r = v: n = v)
                    ex, ey, ez = rx - cos_vr * vx, ry - cos_vr * vy, rz - cos_vr * vz
                    inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
                    ex, ey, ez = nan_to_num(ex * inv, big), nan_to_num(ey * inv, big), nan_to_num(ez * inv, big)
                    ct, st = ct_[q], st_[q]
                    nxq[q], nyq[q], nzq[q] = ct * vx + st * ex, ct * vy + st * ey, ct * vz + st * ez
                    m, m_spread = lk[2 * F + 3, q], lk[2 * F + 5, q]
                    member = mem[q]
                    lo = min(max(int(member), 0), F - 2)
                    at = itg[lo, q] + (itg[lo + 1, q] - itg[lo, q]) * (member - lo)
                    cof[q] = sq[q] / at
                    flags = flq[q]
                    if off_[q]:
                        flags |= 16
                    m_rel = nan_to_num(m_spread / m, big)
                    n_deg = nan_to_num(shu[q], big) * deg * 0.5
                    c_ = cfq[q] / (1.0 + (m_rel / scale_m) ** 2 + (n_deg / scale_n) ** 2)
                    it, wt = int(tcell[q]), tw[q]
                    resolved = resolved_sigma[it] * (1 - wt) + resolved_sigma[it + 1] * wt
                    below = sigma < resolved
                    if below:
                        flags |= 8
                    limit = resid_limit * maximum(sigma2, 1e-12)
                    if has_noise:
                        limit = limit + 4.5 * noise_rel
                    if sigma2 < 0 or nmu[q] > 1.0 or res[q] > limit:
                        flags |= 16
                    if not math.isfinite(m) and not below:
                        flags |= 64
                    if has_noise:
                        predicted = 1.5 * noise_rel / maximum(6 * sigma2, 1e-6)
                        c_ *= 1.0 / (1.0 + (predicted / 0.1) ** 2)
                    cfq[q] = c_
                    flq[q] = flags
                # no specular signal: what the numpy path computes from a NaN reflection vector
                for l in range(n):
                    x = u64(x0 + l)
                    a_sigma[y, x] = a_m[y, x] = a_alpha[y, x] = a_mu[y, x] = a_tail[y, x] = nan
                    a_tailu[y, x] = a_coeff[y, x] = nan
                    flg[l] = flg[l] | 64  # out_of_table: no m, and not below the resolution
                for q in range(ns):
                    l = sel[q]
                    x = u64(x0) + l
                    a_sigma[y, x], a_m[y, x], a_alpha[y, x] = sg[q], lk[2 * F + 3, q], lk[2 * F + 4, q]
                    a_mu[y, x], a_tail[y, x], a_tailu[y, x] = lk[2 * F + 5, q], tail_[q], tailu_[q]
                    a_coeff[y, x] = cof[q]
                    flg[l], conf[l] = flq[q], cfq[q]
                if do_aniso:
                    for q in range(ns):
                        x = u64(x0) + sel[q]
                        theta = thq[q]
                        nx, ny, nz = nxq[q], nyq[q], nzq[q]
                        s1, s2, e1x, e1y, e1z = cov[0, q], cov[1, q], cov[2, q], cov[3, q], cov[4, q]
                        sig1, sig2 = math.sqrt(maximum(s1, 0.0)), math.sqrt(maximum(s2, 0.0))
                        a_s1[y, x], a_s2[y, x] = sig1, sig2
                        it, wt = locate(ag0, ainv, an, theta, False)
                        i1_, w1 = locate(gg0, ginv, gn, sig1, False)
                        i2_, w2 = locate(gg0, ginv, gn, sig2, False)
                        for k in range(2):
                            acc = 0.0
                            for dt in range(2):
                                ft = wt if dt else 1 - wt
                                for da in range(2):
                                    fa = w1 if da else 1 - w1
                                    for db in range(2):
                                        fb = w2 if db else 1 - w2
                                        acc += aniso_tab[it + dt, i1_ + da, i2_ + db, k] * (ft * fa * fb)
                            if k == 0:
                                a_m1[y, x] = acc
                            else:
                                a_m2[y, x] = acc
                        dn = e1x * nx + e1y * ny + e1z * nz
                        tx, ty, tz = e1x - dn * nx, e1y - dn * ny, e1z - dn * nz
                        inv = 1.0 / math.sqrt(tx * tx + ty * ty + tz * tz)
                        a_tangent[y, x, 0], a_tangent[y, x, 1], a_tangent[y, x, 2] = tx * inv, ty * inv, tz * inv
                    for l in range(n):
                        if not (sfull[l] > 0):
                            x = u64(x0 + l)
                            a_s1[y, x] = a_s2[y, x] = a_m1[y, x] = a_m2[y, x] = nan
                            a_tangent[y, x, 0] = a_tangent[y, x, 1] = a_tangent[y, x, 2] = nan
            elif do_normals:
                for q in range(n_spec):
                    hx, hy, hz = rx_[q] + vx_[q], ry_[q] + vy_[q], rz_[q] + vz_[q]
                    inv = 1.0 / math.sqrt(hx * hx + hy * hy + hz * hz)
                    nxq[q], nyq[q], nzq[q] = hx * inv, hy * inv, hz * inv
            if do_normals:
                for q in range(n_spec):
                    l = sel[q]
                    nxd[l], nyd[l], nzd[l], th[l] = nxq[q], nyq[q], nzq[q], thq[q]
            # --- what every pixel gets: the specular normal, view angle, albedo, confidence, validity
            if do_normals:
                for l in range(n):
                    x = u64(x0 + l)
                    specular = sfull[l] > 0
                    # no specular signal: what the numpy path computes from a NaN reflection vector
                    a_nspec[y, x, 0] = nxd[l] if specular else nan
                    a_nspec[y, x, 1] = nyd[l] if specular else nan
                    a_nspec[y, x, 2] = nzd[l] if specular else nan
                    view_deg = th[l] * deg if specular else nan
                    a_view[y, x] = view_deg
                    flg[l] = flg[l] | 32 if view_deg > grazing_deg else flg[l]
            if ca == 3:
                for l in range(n):
                    x = u64(x0 + l)
                    ir = np.float32(irr[l])
                    for c in range(3):
                        albedo_out[y, x, c] = nan_to_num(np.float32(fullD[l, c]) / ir if do_normals else fullD[l, c],
                                                         big)
            else:
                for l in range(n):
                    x = u64(x0 + l)
                    for c in range(ca):
                        albedo_out[y, x, c] = nan_to_num(np.float32(fullD[l, c]) / np.float32(irr[l])
                                                         if do_normals else fullD[l, c], big)
            for j in range(soft.shape[0]):
                bit, factor = int(soft[j, 0]), soft[j, 1]
                for l in range(n):
                    conf[l] = conf[l] * factor if flg[l] & bit else conf[l]
            for l in range(n):
                x = u64(x0 + l)
                flags = flg[l]
                c_ = np.float32(0.0 if (flags & hard) or not (sfull[l] > 0) else conf[l])
                a_conf[y, x] = c_
                flags_out[y, x] = flags
                valid_out[y, x] = 1 if c_ >= min_conf else 0
