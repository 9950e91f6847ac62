/*
 * Baseline for bench/bench_core.py: the per-frame work of the learning core written the
 * way the DelFly camera board's firmware does it -- scalar loops, integer (uint8) patches
 * and textons, insertion-sorted k nearest neighbours, and a full pair search over the
 * whole store for every sample inserted into the clustered store.
 *
 * Written for this project (not copied from the firmware). Each bench_* function times
 * its own loop with CLOCK_MONOTONIC and returns seconds per call, so ctypes overhead is
 * not charged to the baseline.
 */
#define _POSIX_C_SOURCE 199309L
#include <float.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

static double now_s(void)
{
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* Texton histogram of an RGB image: nearest texton (squared Euclidean, integers) of each
 * patch; patches are grouped per region, patches_per_region at a time. */
void texton_histogram(const uint8_t *image, int width, const uint8_t *textons,
                      int num_textons, int patch, const int *origin_y, const int *origin_x,
                      int num_patches, int patches_per_region, float *histograms)
{
  int num_regions = num_patches / patches_per_region;
  memset(histograms, 0, sizeof(float) * (size_t)(num_regions * num_textons));
  int texton_size = patch * patch * 3;
  for (int p = 0; p < num_patches; p++) {
    int best = 0;
    int32_t best_dist = INT32_MAX;
    for (int t = 0; t < num_textons; t++) {
      const uint8_t *tex = textons + t * texton_size;
      int32_t dist = 0;
      for (int y = 0; y < patch; y++) {
        const uint8_t *row = image + ((origin_y[p] + y) * width + origin_x[p]) * 3;
        for (int x = 0; x < patch * 3; x++) {
          int32_t d = (int32_t)row[x] - (int32_t)tex[y * patch * 3 + x];
          dist += d * d;
        }
      }
      if (dist < best_dist) {
        best_dist = dist;
        best = t;
      }
    }
    histograms[(p / patches_per_region) * num_textons + best] += 1.0f;
  }
  for (int i = 0; i < num_regions * num_textons; i++) {
    histograms[i] /= (float)patches_per_region;
  }
}

/* k-NN estimate: mean of the labels of the k nearest stored points. */
double knn_estimate(const double *points, const double *labels, int count, int dims,
                    const double *query, int k)
{
  double best_dist[64];
  double best_label[64];
  int found = 0;
  if (k > 64) k = 64;
  for (int i = 0; i < count; i++) {
    double dist = 0.0;
    for (int j = 0; j < dims; j++) {
      double d = points[i * dims + j] - query[j];
      dist += d * d;
    }
    if (found < k || dist < best_dist[found - 1]) {
      int pos = found < k ? found++ : k - 1;
      while (pos > 0 && best_dist[pos - 1] > dist) {
        best_dist[pos] = best_dist[pos - 1];
        best_label[pos] = best_label[pos - 1];
        pos--;
      }
      best_dist[pos] = dist;
      best_label[pos] = labels[i];
    }
  }
  double sum = 0.0;
  for (int i = 0; i < found; i++) sum += best_label[i];
  return found ? sum / found : 0.0;
}

/* Insert a batch into a store of at most `capacity` points (arrays sized for
 * capacity + batch): append the batch, then for each point over capacity search ALL pairs
 * of not-yet-paired points for the closest one (the firmware cannot keep a distance matrix
 * in 192 kB), and finally replace every chosen pair by its average, compacting in order. */
void clustered_insert(double *points, double *labels, int *count, int capacity, int dims,
                      const double *new_points, const double *new_labels, int batch,
                      unsigned char *used, int *pair_i, int *pair_j)
{
  int n = *count;
  memcpy(points + n * dims, new_points, sizeof(double) * (size_t)(batch * dims));
  memcpy(labels + n, new_labels, sizeof(double) * (size_t)batch);
  n += batch;
  int excess = n - capacity;
  if (excess <= 0) {
    *count = n;
    return;
  }
  memset(used, 0, (size_t)n);
  for (int e = 0; e < excess; e++) {
    int best_i = -1, best_j = -1;
    double best = DBL_MAX;
    for (int i = 0; i < n; i++) {
      if (used[i]) continue;
      for (int j = i + 1; j < n; j++) {
        if (used[j]) continue;
        double dist = 0.0;
        for (int d = 0; d < dims; d++) {
          double diff = points[i * dims + d] - points[j * dims + d];
          dist += diff * diff;
        }
        if (dist < best) {
          best = dist;
          best_i = i;
          best_j = j;
        }
      }
    }
    used[best_i] = used[best_j] = 1;
    pair_i[e] = best_i;
    pair_j[e] = best_j;
  }
  memset(used, 0, (size_t)n);
  for (int e = 0; e < excess; e++) {
    int i = pair_i[e], j = pair_j[e];
    for (int d = 0; d < dims; d++) {
      points[i * dims + d] = 0.5 * (points[i * dims + d] + points[j * dims + d]);
    }
    labels[i] = 0.5 * (labels[i] + labels[j]);
    used[j] = 1; /* dropped */
  }
  int m = 0;
  for (int i = 0; i < n; i++) {
    if (used[i]) continue;
    if (m != i) {
      memcpy(points + m * dims, points + i * dims, sizeof(double) * (size_t)dims);
      labels[m] = labels[i];
    }
    m++;
  }
  *count = m;
}

double bench_histogram(const uint8_t *image, int width, const uint8_t *textons,
                       int num_textons, int patch, const int *origin_y, const int *origin_x,
                       int num_patches, int patches_per_region, float *histograms, int repeats)
{
  double start = now_s();
  for (int r = 0; r < repeats; r++) {
    texton_histogram(image, width, textons, num_textons, patch, origin_y, origin_x,
                     num_patches, patches_per_region, histograms);
  }
  return (now_s() - start) / repeats;
}

double bench_knn(const double *points, const double *labels, int count, int dims,
                 const double *queries, int num_queries, int k, double *estimates, int repeats)
{
  double start = now_s();
  for (int r = 0; r < repeats; r++) {
    for (int q = 0; q < num_queries; q++) {
      estimates[q] = knn_estimate(points, labels, count, dims, queries + q * dims, k);
    }
  }
  return (now_s() - start) / ((double)repeats * num_queries);
}

/* Seconds per batch insertion, each repetition starting from the same initial store
 * (copying it back is not timed). */
double bench_clustered_insert(const double *init_points, const double *init_labels,
                              int init_count, int capacity, int dims,
                              const double *new_points, const double *new_labels, int batch,
                              double *points, double *labels, int *count,
                              unsigned char *used, int *pair_i, int *pair_j, int repeats)
{
  double total = 0.0;
  for (int r = 0; r < repeats; r++) {
    memcpy(points, init_points, sizeof(double) * (size_t)(init_count * dims));
    memcpy(labels, init_labels, sizeof(double) * (size_t)init_count);
    *count = init_count;
    double start = now_s();
    clustered_insert(points, labels, count, capacity, dims, new_points, new_labels, batch,
                     used, pair_i, pair_j);
    total += now_s() - start;
  }
  return total / repeats;
}
