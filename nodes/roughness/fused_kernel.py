"""The compiled per-pixel pass of ``fused.py`` (imported on first use: importing numba takes ~0.5 s).

Each helper mirrors one numpy function of the reference path for a single
value (named in its docstring), NaN semantics included: numpy's maximum
and clip propagate NaN, fmax and nan_to_num do not.
"""

import math

import numba
import numpy as np

jit = numba.njit(nogil=True, cache=True, error_model="numpy", fastmath={"contract"})
#: the helpers are inlined where numba compiles the kernel (LLVM would keep some as calls)
helper = numba.njit(nogil=True, cache=True, error_model="numpy", fastmath={"contract"}, inline="always")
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
def locate(g0, inv, n, x, clamp):
    """lut._locate for one value: (cell, weight); the weight is NaN outside the grid unless clamped."""
    top = n - 1
    f = (x - g0) * inv
    inside = clamp or ((f >= -1e-6) and (f <= top + 1e-6))
    if not (f >= 0.0):
        f = 0.0
    if f > top:
        f = float(top)
    i = min(int(f), top - 1)
    return i, ((f - i) if inside else nan)


@helper
def interp_into(flat, nb, K, ia, wa, ib, wb, k0, count, out, row):
    """Channels k0 .. k0 + count of a table flattened as [(a * nb + b) * K + k], bilinear in float32 (as
    lut._interp2 computes it): out[row, :count]. Contiguous channels, so the loop vectorises; ``row``
    rather than a view out[row], whose reference count would be updated per pixel."""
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
        out[r, j] = lo + (hi - lo) * wa32


@helper
def fresnel_member(s_full, integrals, row, f0, F, h):
    """estimate._fresnel_member for one pixel, its lobe integrals ``integrals[row]`` (``h``: scratch of F).

    All F residuals first, then the first member at or below zero found by selects,
    not an early exit: where it lies changes from pixel to pixel, a branch would
    mispredict.
    """
    for j in range(F):
        hj = s_full / integrals[row, j] - f0[j]
        h[j] = hj if math.isfinite(hj) else math.inf  # outside a member's table: treat as below it
    k = F
    for j in range(F - 1, -1, -1):
        k = j if h[j] <= 0 else k
    lo = min(max(k - 1, 0), F - 2)
    h0, h1 = h[lo], h[lo + 1]
    t = h0 / (h0 - h1)
    t = 0.0 if t != t else (0.0 if t < 0 else (1.0 if t > 1 else t))
    c = float(np.float32(lo + t))  # float32, as the numpy path's member index
    c = 0.0 if k == 0 else c
    return F - 1.0 if k == F else c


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


#: Pixels per stage: a row is processed in chunks, each stage over the chunk's pixels before the next stage, so
#: the specular stages can run over the pixels with specular signal only (``sel``) and a chunk's state stays in
#: the first-level cache.
CHUNK = 256


@jit
def kernel(spec, diff, r0, r1, width, view, decode, idx, i_full, sat, noise_k, modes, params, soft, tables,
           out2, out3, albedo_out, flags_out, valid_out):
    cells, members, shape_tab, diffuse_tab, aniso_tab, grids, f0, resolved_sigma = tables
    K = cells.shape[2]
    cells_flat = cells.reshape(-1)
    members_flat = members.reshape(-1)
    shape_flat = shape_tab.reshape(-1)
    diffuse_flat = diffuse_tab.reshape(-1)
    KM = members.shape[2] * members.shape[3]
    do_normals, do_rough, do_aniso, trace = modes[0] != 0, modes[1] != 0, modes[2] != 0, modes[3] != 0
    has_sat, has_noise, noise_map, nonlinear = modes[4] != 0, modes[5] != 0, modes[6] != 0, modes[7] != 0
    shape_iterations, hard = modes[8], modes[9]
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
    rowS = np.empty((n_mom, width))
    rowD = np.empty((4, width))  # the diffuse's moments 1, x, y, z: all the estimate reads of it
    mono = np.empty(width)
    rowF = np.empty((width, ca))
    d_moments = np.array([i1, ix, iy, iz]) if ix >= 0 else np.array([i1])
    d_used = np.zeros(n_pat, np.bool_)
    for j in range(n_pat):
        for i in range(len(d_moments)):
            d_used[j] |= decode[d_moments[i], j] != 0.0
    # a chunk's state, one value per pixel (see CHUNK)
    P = CHUNK
    flg = np.empty(P, np.int64)
    conf, nrel, irr = np.empty(P), np.empty(P), np.empty(P)
    vv, rr, nn = np.empty((P, 3)), np.empty((P, 3)), np.empty((P, 3))
    eq = np.empty((P, 5))  # E[q0], E[q1], E[q2], E[q-1], E[q-2]
    nmu, cvr, am, th = np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    sg2, res, sg, gg, gno = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    cov = np.empty((P, 5))  # sigma1^2, sigma2^2, e1 (trace method and anisotropic maps)
    ia_, ib_ = np.empty(P, np.int64), np.empty(P, np.int64)
    wa_, wb_ = np.empty(P), np.empty(P)
    lk = np.empty((P, K), np.float32)
    itg = np.empty((P, F))
    tail_, tailu_, shw, shu, mem = np.empty(P), np.empty(P), np.empty(P), np.empty(P), np.empty(P)
    off_ = np.zeros(P, np.bool_)
    sel = np.empty(P, np.uint64)  # unsigned: see u64
    hF = np.empty(F)
    sh8 = np.empty((1, 8), np.float32)
    small = np.empty((1, 4), np.float32)  # a lookup's few values (diffuse bias and irradiance, lobe shape)
    for y in range(r0, r1):
        # the row's moments, pattern by pattern: one tuple lookup per row and contiguous loops over x
        rowS[:] = 0.0
        rowD[:] = 0.0
        for j in range(n_pat):
            a = spec[j]
            for x in range(width):
                acc = 0.0
                for c in range(cs):
                    acc += a[y, x, c]
                mono[x] = acc / cs
            for i in range(n_mom):
                k = decode[i, j]
                if k != 0.0:
                    for x in range(width):
                        rowS[i, x] += mono[x] * k
            b = diff[j]
            if d_used[j]:  # (the second-order diffuse photographs are not read: nothing uses their moments)
                for x in range(width):
                    acc = 0.0
                    for c in range(cd):
                        acc += b[y, x, c]
                    mono[x] = acc / cd
                for i in range(len(d_moments)):
                    k = decode[d_moments[i], j]
                    if k != 0.0:
                        for x in range(width):
                            rowD[i, x] += mono[x] * k
            if j == i_full:
                k = decode[0, i_full]
                for x in range(width):
                    for c in range(ca):
                        rowF[x, c] = b[y, x, c] * k
        vy0 = y - r0
        for x0 in range(0, width, P):
            n = min(P, width - x0)
            # Pixels with specular signal: the others have no reflection vector (E[w] = m_w / m_1 is NaN), so
            # every specular map is NaN there and is written so at the end without computing it.
            n_spec = 0
            # --- signal, saturation, noise
            for l in range(n):
                x = x0 + l
                s_full = rowS[i1, x]
                d1 = rowD[0, x]
                a_spec[y, x] = s_full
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
                if s_full > 0:
                    sel[n_spec] = l
                    n_spec += 1
            if do_normals:
                # --- reflection vector and view angle
                for l in sel[:n_spec]:
                    x = u64(x0) + l
                    vx, vy, vz = view[vy0, x, 0], view[vy0, x, 1], view[vy0, x, 2]
                    s_full = rowS[i1, x]
                    inv1 = 1.0 / s_full if s_full > 0 else nan
                    mux, muy, muz = rowS[ix, x] * inv1, rowS[iy, x] * inv1, rowS[iz, x] * inv1
                    nm = math.sqrt(mux * mux + muy * muy + muz * muz)
                    inv = 1.0 / nm
                    rx, ry, rz = mux * inv, muy * inv, muz * inv
                    cos_vr = clip(vx * rx + vy * ry + vz * rz, -1.0, 1.0)
                    a_meas = math.acos(cos_vr) if cos_vr == cos_vr else nan
                    vv[l, 0], vv[l, 1], vv[l, 2] = vx, vy, vz
                    rr[l, 0], rr[l, 1], rr[l, 2] = rx, ry, rz
                    nmu[l], cvr[l], am[l], th[l] = nm, cos_vr, a_meas, a_meas * 0.5
                    if do_rough:
                        eq[l, 0], eq[l, 1], eq[l, 2] = rowS[iq0, x] * inv1, rowS[iq1, x] * inv1, rowS[iq2, x] * inv1
                        if iqm1 >= 0 and iqm2 >= 0:
                            eq[l, 3], eq[l, 4] = rowS[iqm1, x] * inv1, rowS[iqm2, x] * inv1
                # --- the diffuse normal: the layout's bias removed (lut.diffuse_correct)
                for l in range(n):
                    x = x0 + l
                    px, py, pz = rowD[1, x], rowD[2, x], rowD[3, x]
                    inv = 1.0 / math.sqrt(px * px + py * py + pz * pz)
                    px, py, pz = px * inv, py * inv, pz * inv
                    so = 1.0 / (abs(px) + abs(py) + abs(pz))
                    oa, ob = px * so, py * so
                    if pz < 0:
                        oa, ob = math.copysign(1 - abs(ob), oa), math.copysign(1 - abs(oa), ob)
                    ia, wa = locate(og0, oinv, on, oa, True)
                    ib, wb = locate(og0, oinv, on, ob, True)
                    interp_into(diffuse_flat, on, 4, ia, wa, ib, wb, 0, 4, small, 0)
                    nx, ny, nz = px + small[0, 0], py + small[0, 1], pz + small[0, 2]
                    irr[l] = small[0, 3]
                    inv = 1.0 / math.sqrt(nx * nx + ny * ny + nz * nz)
                    a_ndiff[y, x, 0], a_ndiff[y, x, 1], a_ndiff[y, x, 2] = nx * inv, ny * inv, nz * inv
            if do_rough:
                # --- sigma^2 as the tables define it (lut.estimate_sigma2), the tail statistic g
                for l in sel[:n_spec]:
                    rx, ry, rz = rr[l, 0], rr[l, 1], rr[l, 2]
                    if trace or do_aniso:
                        q0, q2 = eq[l, 0], eq[l, 2]
                        mzz = (2 * q0 + 1) / 3
                        mxx, myy = (1 - mzz + 2 * q2) / 2, (1 - mzz - 2 * q2) / 2
                        s1, s2, e1x, e1y, e1z = tangent_covariance(rx, ry, rz, mxx, myy, mzz, eq[l, 4], eq[l, 1],
                                                                   eq[l, 3])
                        cov[l, 0], cov[l, 1], cov[l, 2], cov[l, 3], cov[l, 4] = s1, s2, e1x, e1y, e1z
                    if trace:
                        sigma2 = (cov[l, 0] + cov[l, 1]) / 2
                        resid = nan
                    else:
                        # moments.ShapedSigma: p in the plane of v and r, perpendicular to r; s = r x p
                        vx, vy, vz = vv[l, 0], vv[l, 1], vv[l, 2]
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
                        e0, e1, e2 = eq[l, 0], eq[l, 1], eq[l, 2]
                        k0 = (e0 * q0 + e1 * q1 + e2 * q2) * iqq
                        alpha_g = (a0 * q0 + a1 * q1 + a2 * q2) * iqq
                        beta_g = (b0 * q0 + b1 * q1 + b2 * q2) * iqq
                        dd = 0.0
                        cc = 0.0
                        sigma2 = (1.0 - k0) / 3.0
                        for _ in range(shape_iterations):
                            ia, wa = locate(tg0, tinv, tn, th[l], True)
                            ib, wb = locate(sg0, sinv, sn, math.sqrt(maximum(sigma2, 0.0)), False)
                            interp_into(shape_flat, sn, 2, ia, wa, ib, wb, 0, 2, small, 0)
                            dd, cc = nan_to_num(small[0, 0], big), nan_to_num(small[0, 1], big)
                            sigma2 = (1.0 - (k0 - dd * alpha_g - cc * beta_g)) / 3.0
                        f0_, f1_, f2_ = e0 - dd * a0 - cc * b0, e1 - dd * a1 - cc * b1, e2 - dd * a2 - cc * b2
                        kk = (f0_ * q0 + f1_ * q1 + f2_ * q2) / qq
                        g0_, g1_, g2_ = f0_ - kk * q0, f1_ - kk * q1, f2_ - kk * q2
                        resid = math.sqrt((g0_ * g0_ + g1_ * g1_ + g2_ * g2_) / qq)
                    sg2[l], res[l] = sigma2, resid
                    sg[l] = math.sqrt(maximum(sigma2, 0.0))
                    gg[l] = (1.0 - nmu[l]) / maximum(sigma2, 1e-12)
                    gno[l] = 1.5 * nrel[l] / maximum(sigma2, 1e-12)
                for _ in range(2):
                    # look up, correct the mirror angle by the off-specular shift, look up again
                    for l in sel[:n_spec]:
                        ia, wa = locate(tg0, tinv, tn, th[l], True)
                        ib, wb = locate(sg0, sinv, sn, sg[l], False)
                        ia_[l], wa_[l], ib_[l], wb_[l] = ia, wa, ib, wb
                        interp_into(cells_flat, sn, K, ia, wa, ib, wb, 0, K, lk, l)
                    for l in sel[:n_spec]:
                        tb, tgx, tsc = lk[l, 2 * F], lk[l, 2 * F + 1], lk[l, 2 * F + 2]
                        gap = tgx - tb
                        tail = (gg[l] - tb) / gap if gap > 0.01 else nan
                        scatter = nan_to_num(tsc, big)
                        if has_noise:
                            scatter = math.sqrt(scatter * scatter + gno[l] * gno[l])
                        spread = scatter / maximum(gap, 0.01)
                        margin = tail_margin + 3 * spread
                        off_[l] = (tail < -margin) or (tail > 1 + margin)
                        w = clip((nan_to_num(tail, big) - 0.25) * 2.0, 0.0, 1.0)
                        shw[l] = w
                        tail_[l] = tail
                        tailu_[l] = spread if math.isfinite(tail) else nan
                        for j in range(F):
                            itg[l, j] = (1 - w) * lk[l, j] + w * lk[l, F + j]
                        mem[l] = fresnel_member(rowS[i1, u64(x0) + l], itg, l, f0, F, hF)
                    for l in sel[:n_spec]:
                        member = mem[l]
                        lo = min(max(int(member), 0), F - 2)
                        interp_into(members_flat, sn, KM, ia_[l], wa_[l], ib_[l], wb_[l], lo * 4, 8, sh8, 0)
                        wm32 = np.float32(member - lo)
                        w = shw[l]
                        sh0 = sh8[0, 0] + (sh8[0, 4] - sh8[0, 0]) * wm32
                        sh1 = sh8[0, 1] + (sh8[0, 5] - sh8[0, 1]) * wm32
                        sh2 = sh8[0, 2] + (sh8[0, 6] - sh8[0, 2]) * wm32
                        sh3 = sh8[0, 3] + (sh8[0, 7] - sh8[0, 3]) * wm32
                        shift = (1 - w) * sh0 + w * sh2
                        shift_u = (1 - w) * sh1 + w * sh3
                        shu[l] = shift_u
                        cs_ = nan_to_num(shift, big)
                        us_ = nan_to_num(shift_u, big)
                        sgn = 1.0 if cs_ > 0 else (-1.0 if cs_ < 0 else 0.0)
                        applied = sgn * min(abs(cs_), 2 * max(abs(cs_) - us_, 0.0))
                        if off_[l]:
                            applied = 0.0
                        th[l] = clip((am[l] - applied) * 0.5, 0.0, math.pi / 2)
                # --- the normal, the maps read at the final view angle, flags and confidence
                for l in sel[:n_spec]:
                    x = u64(x0) + l
                    vx, vy, vz = vv[l, 0], vv[l, 1], vv[l, 2]
                    rx, ry, rz = rr[l, 0], rr[l, 1], rr[l, 2]
                    cos_vr, theta, sigma, sigma2 = cvr[l], th[l], sg[l], sg2[l]
                    noise_rel = nrel[l]
                    # n: v turned by theta_v towards r, in their plane (e2 undefined when r = v: n = v)
                    ex, ey, ez = rx - cos_vr * vx, ry - cos_vr * vy, rz - cos_vr * vz
                    inv = 1.0 / math.sqrt(ex * ex + ey * ey + ez * ez)
                    ex, ey, ez = nan_to_num(ex * inv, big), nan_to_num(ey * inv, big), nan_to_num(ez * inv, big)
                    ct, st = math.cos(theta), math.sin(theta)
                    nn[l, 0], nn[l, 1], nn[l, 2] = ct * vx + st * ex, ct * vy + st * ey, ct * vz + st * ez
                    m, m_spread = lk[l, 2 * F + 3], lk[l, 2 * F + 5]
                    a_sigma[y, x] = sigma
                    a_m[y, x] = m
                    a_alpha[y, x] = lk[l, 2 * F + 4]
                    a_mu[y, x] = m_spread
                    a_tail[y, x] = tail_[l]
                    a_tailu[y, x] = tailu_[l]
                    member = mem[l]
                    lo = min(max(int(member), 0), F - 2)
                    at = itg[l, lo] + (itg[l, lo + 1] - itg[l, lo]) * (member - lo)
                    a_coeff[y, x] = rowS[i1, x] / at
                    flags = flg[l]
                    if off_[l]:
                        flags |= 16
                    m_rel = nan_to_num(m_spread / m, big)
                    n_deg = nan_to_num(shu[l], big) * deg * 0.5
                    c_ = conf[l] / (1.0 + (m_rel / scale_m) ** 2 + (n_deg / scale_n) ** 2)
                    it, wt = locate(tg0, tinv, tn, theta, True)
                    resolved = resolved_sigma[it] * (1 - wt) + resolved_sigma[it + 1] * wt
                    below = sigma < resolved
                    if below:
                        flags |= 8
                    limit = resid_limit * maximum(sigma2, 1e-12)
                    if has_noise:
                        limit = limit + 4.5 * noise_rel
                    if sigma2 < 0 or nmu[l] > 1.0 or res[l] > limit:
                        flags |= 16
                    if not math.isfinite(m) and not below:
                        flags |= 64
                    if has_noise:
                        predicted = 1.5 * noise_rel / maximum(6 * sigma2, 1e-6)
                        c_ *= 1.0 / (1.0 + (predicted / 0.1) ** 2)
                    conf[l] = c_
                    flg[l] = flags
                if do_aniso:
                    for l in sel[:n_spec]:
                        x = u64(x0) + l
                        theta = th[l]
                        nx, ny, nz = nn[l, 0], nn[l, 1], nn[l, 2]
                        s1, s2, e1x, e1y, e1z = cov[l, 0], cov[l, 1], cov[l, 2], cov[l, 3], cov[l, 4]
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
            elif do_normals:
                for l in sel[:n_spec]:
                    hx, hy, hz = rr[l, 0] + vv[l, 0], rr[l, 1] + vv[l, 1], rr[l, 2] + vv[l, 2]
                    inv = 1.0 / math.sqrt(hx * hx + hy * hy + hz * hz)
                    nn[l, 0], nn[l, 1], nn[l, 2] = hx * inv, hy * inv, hz * inv
            # --- what every pixel gets: the specular normal, view angle, albedo, confidence, validity
            q = 0
            for l in range(n):
                x = x0 + l
                flags = flg[l]
                specular = q < n_spec and sel[q] == u64(l)
                if specular:
                    q += 1
                elif do_normals:
                    # what the numpy path computes from a NaN reflection vector
                    nn[l, 0] = nn[l, 1] = nn[l, 2] = th[l] = nan
                    if do_rough:
                        a_sigma[y, x] = a_m[y, x] = a_alpha[y, x] = a_mu[y, x] = a_tail[y, x] = nan
                        a_tailu[y, x] = a_coeff[y, x] = nan
                        flags |= 64  # out_of_table: no m, and not below the resolution
                        if do_aniso:
                            a_s1[y, x] = a_s2[y, x] = a_m1[y, x] = a_m2[y, x] = nan
                            a_tangent[y, x, 0] = a_tangent[y, x, 1] = a_tangent[y, x, 2] = nan
                if do_normals:
                    a_nspec[y, x, 0], a_nspec[y, x, 1], a_nspec[y, x, 2] = nn[l, 0], nn[l, 1], nn[l, 2]
                    view_deg = th[l] * deg
                    a_view[y, x] = view_deg
                    if view_deg > grazing_deg:
                        flags |= 32
                for c in range(ca):
                    albedo_out[y, x, c] = nan_to_num(np.float32(rowF[x, c]) / np.float32(irr[l])
                                                     if do_normals else rowF[x, c], big)
                c_ = conf[l]
                for j in range(soft.shape[0]):
                    if flags & int(soft[j, 0]):
                        c_ *= soft[j, 1]
                if (flags & hard) or not (rowS[i1, x] > 0):
                    c_ = 0.0
                c_ = np.float32(c_)
                a_conf[y, x] = c_
                flags_out[y, x] = flags
                valid_out[y, x] = 1 if c_ >= min_conf else 0
