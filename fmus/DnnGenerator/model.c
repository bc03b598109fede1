/* DnnGenerator: the offline DNN reference generator x_d -> x_r of reflearn.dnn, in C.
 *
 * Features (reflearn.dnn.features.desired_features): at sample k, x, x', x'' at k .. k+8,
 * by central differences of x_d, x_d(j < 0) = x_d(0):
 *   x'(j) = (x_d(j+1) - x_d(j-1)) / (2 Ts),  x''(j) = (x_d(j+1) - 2 x_d(j) + x_d(j-1)) / Ts^2,
 * laid out [x(k), x'(k), x''(k), x(k+1), ...] (27 values), then x_d(k - l) - x_d(k) for each lag l
 * of the network's history (none, or the tasks family's). Network (the ONNX graph of
 * reflearn.dnn.network.Network.to_onnx):
 *   h0 = (f - mean) / std,  h(i+1) = tanh(W_i h_i + b_i) (last layer without tanh),
 *   x_r_off(k) = f[0] + y_scale * h_L,  all in double precision.
 * Causal with a delay: x_d(k+9) is needed for the features of k, so the step from t_j
 * (input x_d(j)) gives x_r_off(j - 9) at t_j+1, i.e. the output lags x_d by
 * delay_samples = 10 samples; before the first prediction the output is x_d(0).
 * The weights are read once from resources/weights.bin (layout: README.md). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "instance.h"

#define WEIGHTS_FILE "weights.bin"
#define MAGIC "RLDNNGEN"
#define FORMAT_VERSION 2u
#define LOOKAHEAD 8
#define N_FEATURES (3 * (LOOKAHEAD + 1))      /* without a history */
#define MAX_LAG (RING - LOOKAHEAD - 8)         /* the ring holds x_d(k - lag) .. x_d(k + 9) */
#define DESIRED_DELAY (LOOKAHEAD + 1)
#define MAX_LAYERS 64
#define MAX_WIDTH 65536
#define DEFAULT_TS 1e-4
#define S (inst->s.model)

typedef struct {
    unsigned n_layers, n_features, n_history;
    unsigned sizes[MAX_LAYERS + 1];
    unsigned *lags;           /* n_history lags [samples], increasing */
    double sample_time;
    double *mean, *std, y_scale;
    double *W[MAX_LAYERS], *b[MAX_LAYERS];
    double *h, *z, *f;        /* scratch: the widest layer, twice; the features */
    double *values;           /* everything after the header, decoded; the pointers above point into it */
} Net;

static void net_free(void *p) {
    Net *net = (Net *)p;
    if (!net) return;
    free(net->values);
    free(net->h);
    free(net->z);
    free(net->f);
    free(net->lags);
    free(net);
}

static uint32_t le32(const unsigned char *p) {
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static double le64f(const unsigned char *p) {
    uint64_t u = 0;
    for (int i = 7; i >= 0; i--) u = u << 8 | p[i];
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

#define FAIL(...) do { snprintf(inst->message, sizeof inst->message, __VA_ARGS__); goto fail; } while (0)

/* Read and check weights.bin; NULL and a message in inst->message on failure. */
static Net *net_read(Instance *inst) {
    char path[sizeof inst->resources + sizeof WEIGHTS_FILE];
    unsigned char *bytes = NULL;
    Net *net = NULL;
    FILE *f = NULL;
    f = resource_open(inst, WEIGHTS_FILE, "rb", "the network's weights", "this FMU is the template: "
                      "`reflearn export MODEL_DIR --generator fmu` adds a trained model's weights", path, sizeof path);
    if (!f) return NULL;
    if (fseek(f, 0, SEEK_END) != 0) FAIL("%s: cannot be read", path);
    long size = ftell(f);
    if (size < 0 || fseek(f, 0, SEEK_SET) != 0) FAIL("%s: cannot be read", path);
    size_t n = (size_t)size;
    if (n < 24) FAIL("%s: %zu bytes, too short for the header", path, n);
    bytes = (unsigned char *)malloc(n);
    if (!bytes) FAIL("out of memory reading %s (%zu bytes)", path, n);
    if (fread(bytes, 1, n, f) != n) FAIL("%s: cannot be read", path);
    fclose(f);
    f = NULL;
    if (memcmp(bytes, MAGIC, 8) != 0) FAIL("%s: not a reflearn weights file (magic is not " MAGIC ")", path);
    uint32_t version = le32(bytes + 8), L = le32(bytes + 12);
    if (version != FORMAT_VERSION) FAIL("%s: format version %u, this FMU reads version %u", path, version, FORMAT_VERSION);
    if (L < 1 || L > MAX_LAYERS) FAIL("%s: %u layers, expected 1 to %d", path, L, MAX_LAYERS);
    uint32_t H = le32(bytes + 16);
    if (H > 64) FAIL("%s: a history of %u lags, expected at most 64", path, H);
    size_t off = 20 + 4 * ((size_t)L + 1) + 4 * (size_t)H;
    off = (off + 7) / 8 * 8;
    if (n < off) FAIL("%s: %zu bytes, too short for the header of %u layers and %u lags", path, n, L, H);
    net = (Net *)calloc(1, sizeof *net);
    if (!net) FAIL("out of memory");
    net->n_layers = L;
    net->n_history = H;
    net->n_features = N_FEATURES + H;
    net->lags = (unsigned *)calloc(H + 1, sizeof(unsigned));
    if (!net->lags) FAIL("out of memory");
    for (uint32_t i = 0; i < H; i++) {
        net->lags[i] = le32(bytes + 20 + 4 * ((size_t)L + 1) + 4 * i);
        if (net->lags[i] < 1 || net->lags[i] > MAX_LAG || (i > 0 && net->lags[i] <= net->lags[i - 1]))
            FAIL("%s: lag %u is %u samples, expected increasing lags of 1 to %d", path, i, net->lags[i], MAX_LAG);
    }
    size_t count = 1 + 2 * (size_t)net->n_features + 1, widest = 1;   /* sample time, mean, std, y_scale */
    for (uint32_t i = 0; i <= L; i++) {
        net->sizes[i] = le32(bytes + 20 + 4 * i);
        if (net->sizes[i] < 1 || net->sizes[i] > MAX_WIDTH) FAIL("%s: layer size %u is %u, expected 1 to %d", path, i, net->sizes[i], MAX_WIDTH);
        if (net->sizes[i] > widest) widest = net->sizes[i];
        if (i > 0) count += (size_t)net->sizes[i] * (net->sizes[i - 1] + 1);
    }
    if (net->sizes[0] != net->n_features)
        FAIL("%s: the network takes %u inputs, the features are %u", path, net->sizes[0], net->n_features);
    if (net->sizes[L] != 1) FAIL("%s: the network has %u outputs, expected 1", path, net->sizes[L]);
    if (n != off + 8 * count) FAIL("%s: %zu bytes, the header of layer sizes needs exactly %zu", path, n, off + 8 * count);
    net->values = (double *)malloc(count * sizeof(double));
    net->h = (double *)malloc(widest * sizeof(double));
    net->z = (double *)malloc(widest * sizeof(double));
    net->f = (double *)malloc(net->n_features * sizeof(double));
    if (!net->values || !net->h || !net->z || !net->f) FAIL("out of memory for the network (%zu values)", count);
    for (size_t i = 0; i < count; i++) {
        net->values[i] = le64f(bytes + off + 8 * i);
        if (!isfinite(net->values[i])) FAIL("%s: value %zu (byte %zu) is not finite", path, i, off + 8 * i);
    }
    double *v = net->values;
    net->sample_time = *v++;
    net->mean = v; v += net->n_features;
    net->std = v; v += net->n_features;
    net->y_scale = *v++;
    for (uint32_t i = 0; i < L; i++) {
        net->W[i] = v; v += (size_t)net->sizes[i + 1] * net->sizes[i];
        net->b[i] = v; v += net->sizes[i + 1];
    }
    if (!(net->sample_time > 0)) FAIL("%s: sample time %g s, expected > 0", path, net->sample_time);
    for (unsigned j = 0; j < net->n_features; j++)
        if (!(net->std[j] > 0)) FAIL("%s: std of feature %d is %g, expected > 0", path, j, net->std[j]);
    free(bytes);
    return net;
fail:
    if (f) fclose(f);
    free(bytes);
    net_free(net);
    return NULL;
}

/* Ts = 0 after instantiation and reset (the host cannot read it before initialisation):
 * it then becomes the trained sample time; a Ts the host set must equal it. */
double model_sample_time(const Instance *inst) { return V(inst, Ts) > 0 ? V(inst, Ts) : DEFAULT_TS; }

void model_start(Instance *inst) {
    memset(&S, 0, sizeof S);
    V(inst, Ts) = 0;
}

const char *model_prepare(Instance *inst) {
    if (!inst->data) {
        inst->data = net_read(inst);
        if (!inst->data) return inst->message;
        inst->data_free = net_free;
    }
    const Net *net = (const Net *)inst->data;
    if (V(inst, Ts) == 0) {
        V(inst, Ts) = net->sample_time;
    } else if (fabs(V(inst, Ts) - net->sample_time) > 1e-9 * net->sample_time) {
        snprintf(inst->message, sizeof inst->message, "Ts = %.12g s, but the network in " WEIGHTS_FILE
                 " was trained at %.12g s", V(inst, Ts), net->sample_time);
        return inst->message;
    }
    return NULL;
}

const char *model_initialize(Instance *inst) {
    S.count = 0;
    S.first = V(inst, x_d);
    V(inst, x_r) = V(inst, x_d);
    return NULL;
}

static double sample_at(const Instance *inst, int64_t j) {
    return j < 0 ? S.first : S.ring[j % RING];
}

/* Advance one sample: push x_d(count); predict x_r_off(count - DESIRED_DELAY) once it exists. */
const char *model_sample(Instance *inst) {
    if (S.count == 0) {
        S.first = V(inst, x_d);
        V(inst, x_r) = S.first;
    }
    S.ring[S.count % RING] = V(inst, x_d);
    int64_t k = S.count - DESIRED_DELAY;
    S.count++;
    if (k < 0) return NULL;
    Net *net = (Net *)inst->data;
    double ts = V(inst, Ts), w[LOOKAHEAD + 3], *f = net->f;
    for (int i = 0; i < LOOKAHEAD + 3; i++) w[i] = sample_at(inst, k - 1 + i);
    for (int i = 0; i <= LOOKAHEAD; i++) {
        f[3 * i] = w[i + 1];
        f[3 * i + 1] = (w[i + 2] - w[i]) / (2 * ts);
        f[3 * i + 2] = (w[i + 2] - 2 * w[i + 1] + w[i]) / (ts * ts);
    }
    for (unsigned i = 0; i < net->n_history; i++) f[N_FEATURES + i] = sample_at(inst, k - (int64_t)net->lags[i]) - f[0];
    double *h = net->h, *z = net->z;
    for (unsigned j = 0; j < net->n_features; j++) h[j] = (f[j] - net->mean[j]) / net->std[j];
    for (unsigned i = 0; i < net->n_layers; i++) {
        unsigned n_in = net->sizes[i], n_out = net->sizes[i + 1];
        const double *W = net->W[i], *b = net->b[i];
        for (unsigned o = 0; o < n_out; o++) {
            double acc = 0;
            const double *row = W + (size_t)o * n_in;
            for (unsigned j = 0; j < n_in; j++) acc += row[j] * h[j];
            acc += b[o];
            z[o] = i + 1 < net->n_layers ? tanh(acc) : acc;
        }
        double *tmp = h; h = z; z = tmp;
    }
    double x_r = f[0] + h[0] * net->y_scale;
    if (!isfinite(x_r)) return "the network's output is not finite";
    V(inst, x_r) = x_r;
    return NULL;
}
