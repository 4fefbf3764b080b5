//! Detection (paper §2.1): hot pixels, the LoG scale space, blobs and
//! centroids.
