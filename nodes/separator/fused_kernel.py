"""The compiled pass of ``fused.py`` (imported on first use: importing numba takes ~0.5 s)."""

import numba
import numpy as np


@numba.njit(nogil=True, cache=True, error_model="numpy")
def pair_kernel(cross, parallel, channels, white_c, white_p, black, inv, two_inv, s_m, d_m, saturated):
    """cross, parallel, s_m, d_m: the frames and outputs flattened (pixels * channels); saturated: (pixels,).

    Two whole-frame loops, each simple enough for LLVM to vectorise (measured on a 4 MP RGB uint16 pair: 14 ms;
    the same loops in blocks of a few thousand pixels, to keep the frames cached between them, 35 ms).
    """
    for i in range(cross.shape[0]):
        c = np.float32(cross[i])
        s_m[i] = (np.float32(parallel[i]) - c) * inv
        d_m[i] = (c - black) * two_inv
    if channels == 1:
        for p in range(saturated.shape[0]):
            saturated[p] = (cross[p] >= white_c) | (parallel[p] >= white_p)
    elif channels == 3:
        for p in range(saturated.shape[0]):
            k = 3 * p
            saturated[p] = ((cross[k] >= white_c) | (parallel[k] >= white_p) | (cross[k + 1] >= white_c) |
                            (parallel[k + 1] >= white_p) | (cross[k + 2] >= white_c) | (parallel[k + 2] >= white_p))
    else:
        for p in range(saturated.shape[0]):
            clipped = False
            for k in range(p * channels, (p + 1) * channels):
                clipped |= (cross[k] >= white_c) | (parallel[k] >= white_p)
            saturated[p] = clipped
