/* A C engine's loop driving a slod fountain through the C ABI (include/slod.h).
 *
 *   cargo build --release -p slod-capi
 *   cc -O2 -Iinclude examples/c/fountain.c target/release/libslod_c.a -lpthread -ldl -lm -o fountain
 *   ./fountain examples/scenes/fountain.toml 300
 *
 * Prints the particle count after N steps and an FNV-1a checksum of the positions' bytes
 * (x, y, z little-endian f32 per particle, in the engine's order); capi/tests/c_example.rs
 * checks both against the same run through the Rust API. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "slod.h"

static int check(SlodStatus s, const char *what) {
    if (s != SLOD_STATUS_OK) {
        fprintf(stderr, "%s: status %d: %s\n", what, (int)s, slod_last_error());
        return 1;
    }
    return 0;
}

static uint64_t fnv1a(const float *xyz, size_t n) {
    uint64_t h = 0xcbf29ce484222325ull;
    const unsigned char *b = (const unsigned char *)xyz;
    for (size_t i = 0; i < n * sizeof(float); i++) {
        h ^= b[i];
        h *= 0x100000001b3ull;
    }
    return h;
}

int main(int argc, char **argv) {
    const char *scene = argc > 1 ? argv[1] : "examples/scenes/fountain.toml";
    int steps = argc > 2 ? atoi(argv[2]) : 300;
    SlodSim *sim = NULL;
    if (check(slod_sim_from_file(scene, &sim), "slod_sim_from_file")) return 1;

    /* A bad step is refused with a message, and changes nothing. */
    if (slod_sim_step(sim, -1.0) != SLOD_STATUS_INVALID) return 1;
    fprintf(stderr, "refused as expected: %s\n", slod_last_error());

    for (int i = 0; i < steps; i++) {
        if (check(slod_sim_step(sim, 1.0 / 60.0), "slod_sim_step")) return 1;
    }
    SlodStepInfo info;
    if (check(slod_sim_info(sim, &info), "slod_sim_info")) return 1;

    /* Ask for the size first, then read into a buffer of our own. */
    size_t need = 0;
    SlodStatus s = slod_sim_positions(sim, NULL, 0, &need);
    if (s != SLOD_STATUS_OK && s != SLOD_STATUS_BUFFER_TOO_SMALL) return check(s, "size");
    float *xyz = malloc(need * sizeof(float) + 1);
    if (check(slod_sim_positions(sim, xyz, need, &need), "slod_sim_positions")) return 1;

    /* Save, load, step both once more: the same bytes. */
    if (check(slod_sim_save(sim, "fountain-c.snapshot"), "slod_sim_save")) return 1;
    SlodSim *again = NULL;
    if (check(slod_sim_load("fountain-c.snapshot", &again), "slod_sim_load")) return 1;
    slod_sim_step(sim, 1.0 / 60.0);
    slod_sim_step(again, 1.0 / 60.0);
    size_t na = 0, nb = 0;
    slod_sim_positions(sim, NULL, 0, &na);
    slod_sim_positions(again, NULL, 0, &nb);
    float *a = malloc(na * sizeof(float) + 1), *b = malloc(nb * sizeof(float) + 1);
    slod_sim_positions(sim, a, na, &na);
    slod_sim_positions(again, b, nb, &nb);
    int resumed = na == nb && memcmp(a, b, na * sizeof(float)) == 0;
    remove("fountain-c.snapshot");

    printf("particles=%llu checksum=%016llx resumed=%s\n", (unsigned long long)info.particles,
           (unsigned long long)fnv1a(xyz, need), resumed ? "bitwise" : "DIFFERENT");
    free(xyz);
    free(a);
    free(b);
    slod_sim_free(again);
    slod_sim_free(sim);
    return resumed ? 0 : 1;
}
