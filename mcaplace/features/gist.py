"""GIST exactly as Torralba's LMgist.m (Oliva & Torralba 2001), vectorised over a batch of images.

Definition (tests/data/gist/README.md): rescale to [0, 255]; prefilter (log, whitening and local contrast
normalisation with a Gaussian of fc = 4 on a 5 px symmetric pad squared to n x n); pad 32 px per side;
32 Gabor filters (4 scales x 8 orientations) applied in the Fourier domain; |response| cropped back and
averaged over 4x4 blocks; 512 values, filter-major, blocks in MATLAB column-major order.
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.fft as sfft

ORIENTATIONS = (8, 8, 8, 8)
BLOCKS = 4
FC_PREFILT = 4.0
BOUNDARY = 32
_PREFILT_PAD = 5
_BATCH = 8  # images per FFT batch: small enough to stay in cache


@functools.cache
def gabor_filters(rows: int, cols: int, orientations: tuple[int, ...] = ORIENTATIONS) -> np.ndarray:
    """LMgist's createGabor for a padded image of rows x cols: (n_filters, rows, cols) float32."""
    fx, fy = np.meshgrid(np.arange(-cols // 2, cols // 2), np.arange(-rows // 2, rows // 2))
    fr = np.fft.fftshift(np.sqrt(fx.astype(np.float64) ** 2 + fy**2))
    t = np.fft.fftshift(np.angle(fx + 1j * fy))
    filters = []
    for i, n_orient in enumerate(orientations):
        for j in range(n_orient):
            f0 = 0.3 / 1.85**i
            sigma_theta = 16 * n_orient**2 / 32**2  # LMgist's param(:, 3)
            tr = t + np.pi / n_orient * j
            tr = tr + 2 * np.pi * (tr < -np.pi) - 2 * np.pi * (tr > np.pi)
            # LMgist divides the radial frequency by the number of columns for both axes.
            filters.append(np.exp(-10 * 0.35 * (fr / cols / f0 - 1) ** 2 - 2 * sigma_theta * np.pi * tr**2))
    return np.stack(filters).astype(np.float32)


@functools.cache
def _prefilter_gaussian(n: int, fc: float) -> np.ndarray:
    s1 = fc / np.sqrt(np.log(2))
    fx, fy = np.meshgrid(np.arange(-n // 2, n // 2), np.arange(-n // 2, n // 2))
    return np.fft.fftshift(np.exp(-(fx.astype(np.float64) ** 2 + fy**2) / s1**2))


def _rescale(images: np.ndarray) -> np.ndarray:
    """Per image to [0, 255]; a constant image (max == min) becomes all zeros instead of NaN."""
    lo = images.min(axis=(1, 2), keepdims=True)
    x = images - lo
    hi = x.max(axis=(1, 2), keepdims=True)
    return np.where(hi > 0, 255.0 * x / np.where(hi > 0, hi, 1.0), 0.0)


def prefilter(images: np.ndarray, fc: float = FC_PREFILT) -> np.ndarray:
    """LMgist's prefilt: (N, H, W) float64 in [0, 255] -> whitened, contrast-normalised (N, H, W)."""
    n_img, h, w = images.shape
    x = np.log(images + 1.0)
    x = np.pad(x, ((0, 0), (_PREFILT_PAD, _PREFILT_PAD), (_PREFILT_PAD, _PREFILT_PAD)), mode="symmetric")
    sn, sm = x.shape[1:]
    n = max(sn, sm)
    n += n % 2
    x = np.pad(x, ((0, 0), (0, n - sn), (0, n - sm)), mode="symmetric")
    # gf is real and even, so both filterings of real images are real: half-spectrum transforms suffice.
    gf = _prefilter_gaussian(n, fc)[:, : n // 2 + 1]
    out = x - sfft.irfft2(sfft.rfft2(x) * gf, s=(n, n))
    local_std = np.sqrt(np.abs(sfft.irfft2(sfft.rfft2(out**2) * gf, s=(n, n))))
    out = out / (0.2 + local_std)
    return out[:, _PREFILT_PAD:sn - _PREFILT_PAD, _PREFILT_PAD:sm - _PREFILT_PAD]


def _block_edges(size: int, blocks: int) -> np.ndarray:
    return np.fix(np.linspace(0, size, blocks + 1)).astype(int)


def _block_means(energy: np.ndarray, blocks: int) -> np.ndarray:
    """(N, F, H, W) -> (N, F, blocks, blocks) means over LMgist's block grid (edges fix(linspace))."""
    n, f, h, w = energy.shape
    if h % blocks == 0 and w % blocks == 0:
        return energy.reshape(n, f, blocks, h // blocks, blocks, w // blocks).mean(axis=(3, 5), dtype=np.float64)
    re, ce = _block_edges(h, blocks), _block_edges(w, blocks)
    out = np.empty((n, f, blocks, blocks))
    for bi in range(blocks):
        for bj in range(blocks):
            out[:, :, bi, bj] = energy[:, :, re[bi]:re[bi + 1], ce[bj]:ce[bj + 1]].mean(axis=(2, 3), dtype=np.float64)
    return out


# Filter values below this fraction of the peak are treated as zero. The error this allows in a response is
# at most 1e-12 * max|FFT| / (rows * cols), far below float32 rounding: the result is the same definition.
_SUPPORT = 1e-12


@functools.cache
def _shifted_filters(rows: int, cols: int, orientations: tuple[int, ...]) -> tuple[np.ndarray, list[slice]]:
    """The filters with their columns fftshifted, and for each the range of columns where it is non-zero.

    Shifting a spectrum by cols/2 columns multiplies the inverse transform by (-1)^n, which |.| removes,
    so the filters can be used in shifted order, where each filter's support is one contiguous range.
    """
    shifted = np.ascontiguousarray(np.fft.fftshift(gabor_filters(rows, cols, orientations), axes=2))
    ranges = []
    for f in shifted:
        nz = np.nonzero(f.max(axis=0) > _SUPPORT * f.max())[0]
        ranges.append(slice(int(nz.min()), int(nz.max()) + 1))
    return shifted, ranges


def _gabor_energy(x: np.ndarray, blocks: int, boundary: int, orientations: tuple[int, ...], workers: int) -> np.ndarray:
    """(N, H, W) prefiltered -> (N, n_filters * blocks^2) block means of |Gabor responses|."""
    n_img, h, w = x.shape
    padded = np.pad(x, ((0, 0), (boundary, boundary), (boundary, boundary)), mode="symmetric")
    rows, cols = padded.shape[1:]
    filters, ranges = _shifted_filters(rows, cols, orientations)
    spectrum = sfft.fft2(padded.astype(np.float32), workers=workers)  # complex64, as LMgist's single precision
    spectrum = np.fft.fftshift(spectrum, axes=2)
    out = np.empty((n_img, len(filters), blocks, blocks), dtype=np.float64)
    half = np.empty((n_img, h, cols), dtype=np.complex64)
    for k, (g, cr) in enumerate(zip(filters, ranges)):
        # Only the central h x w of the inverse transform is kept, and coarse filters are zero over most
        # frequency columns: invert along rows for the non-zero columns only, crop, then along columns.
        response = spectrum[:, :, cr] * g[:, cr]
        half[:, :, : cr.start] = 0
        half[:, :, cr.stop:] = 0
        half[:, :, cr] = sfft.ifft(response, axis=1, overwrite_x=True, workers=workers)[:, boundary:boundary + h]
        energy = np.abs(sfft.ifft(half, axis=2, workers=workers)[:, :, boundary:boundary + w])
        out[:, k] = _block_means(energy[:, None], blocks)[:, 0]
    # MATLAB column-major within each filter: the row block changes fastest.
    return out.transpose(0, 1, 3, 2).reshape(n_img, -1)


def gist(images, blocks: int = BLOCKS, fc: float = FC_PREFILT, boundary: int = BOUNDARY,
         orientations: tuple[int, ...] = ORIENTATIONS, workers: int = 1, threads: int = 1) -> np.ndarray:
    """GIST descriptors of a batch: (N, H, W) uint8 or float -> float32 (N, sum(orientations) * blocks^2).

    Images are used at their size (mcaplace's preprocessing makes them 48x64 first). A constant image
    gives all zeros (LMgist would divide by zero). `threads` > 1 describes batches in parallel threads
    (the FFTs release the GIL); `workers` is scipy.fft's own thread count per transform. Results do not
    depend on either.
    """
    images = np.asarray(images)
    if images.ndim == 2:
        images = images[None]
    if images.ndim != 3:
        raise ValueError(f"gist expects (N, H, W) images, got shape {images.shape}")
    result = np.empty((images.shape[0], sum(orientations) * blocks * blocks), dtype=np.float32)

    def run(start: int) -> None:
        batch = _rescale(images[start:start + _BATCH].astype(np.float64))
        result[start:start + _BATCH] = _gabor_energy(prefilter(batch, fc), blocks, boundary, orientations, workers)

    starts = range(0, images.shape[0], _BATCH)
    if threads > 1 and len(starts) > 1:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(run, starts))
    else:
        for start in starts:
            run(start)
    return result
