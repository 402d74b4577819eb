"""One row of the shipped surrogate graph, written in the subset of Python numba compiles.

:mod:`rta_sdk._surrogate.fused` compiles :func:`eval_row` with numba (extra ``fast``) and checks
it against onnxruntime on every load; the module itself stays importable plain Python (the
tests run it uncompiled as well). The graph (``rta_sdk.lab.training.surrogate._export``):

    P       = [one-hot(x[c] == cats[c, :]) for each label column c | (x[C:] - mean) / scale]
    speed_k = MLP_k(P)                  (dense layers, ReLU between them, none after the last)
    coll_k  = sigmoid(b_k + P . w_k + sum_i (P @ Q_k)[i] * P[i])

Layout of the packed parameters: ``cats`` [C, max categories] with ``ncats`` [C] used per
row; dense layer ``l`` of head ``k`` is ``lay[k, l] = (offset of W, rows, columns, offset
of b)`` into ``wflat`` (W row-major, rows x columns); ``wl`` [K, D], ``wq`` [K, D, D],
``bq`` [K]. ``out`` [2K] receives the K raw speeds, then the K collision probabilities.
"""

from __future__ import annotations

import math

import numpy as np


def eval_row(
    x: np.ndarray,
    cats: np.ndarray,
    ncats: np.ndarray,
    mean: np.ndarray,
    scale: np.ndarray,
    wflat: np.ndarray,
    lay: np.ndarray,
    wl: np.ndarray,
    wq: np.ndarray,
    bq: np.ndarray,
    out: np.ndarray,
) -> None:
    n_cat = ncats.shape[0]
    n_num = mean.shape[0]
    d = wl.shape[1]
    p = np.zeros(d)
    j = 0
    for c in range(n_cat):
        for i in range(ncats[c]):
            if x[c] == cats[c, i]:
                p[j] = 1.0
            j += 1
    for i in range(n_num):
        p[j + i] = (x[n_cat + i] - mean[i]) / scale[i]
    k_heads = lay.shape[0]
    n_lay = lay.shape[1]
    width = 0
    for k in range(k_heads):
        for li in range(n_lay):
            width = max(width, lay[k, li, 2])
    a = np.zeros(max(width, d))
    b = np.zeros(max(width, d))
    for k in range(k_heads):
        for i in range(d):
            a[i] = p[i]
        for li in range(n_lay):
            ow, r, cols, ob = lay[k, li, 0], lay[k, li, 1], lay[k, li, 2], lay[k, li, 3]
            for o in range(cols):
                b[o] = wflat[ob + o]
            for i in range(r):
                ai = a[i]
                if ai != 0.0:
                    base = ow + i * cols
                    for o in range(cols):
                        b[o] += ai * wflat[base + o]
            last = li == n_lay - 1
            for o in range(cols):
                v = b[o]
                a[o] = v if (last or v > 0.0) else 0.0
        out[k] = a[0]
        z = bq[k]
        for i in range(d):
            pi = p[i]
            z += pi * wl[k, i]
            if pi != 0.0:
                t = 0.0
                for m in range(d):
                    t += p[m] * wq[k, m, i]
                z += t * pi
        out[k_heads + k] = 1.0 / (1.0 + math.exp(-z)) if z > -700.0 else 0.0
