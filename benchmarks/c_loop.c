/* A plain hand-written C loop over the 5-FMU closed loop's fmi2 functions
 * (trajectory, controller, plant at 1 ms; sensors, fdi at 10 ms), the
 * reference point of benchmarks/bench_master.py. Instances are created and
 * initialized by Python; this file only steps them, recording every output of
 * every component into a preallocated row buffer, like the master does. */
#include <dlfcn.h>
#include <stddef.h>

typedef int (*doStep_t)(void *, double, double, int);
typedef int (*getR_t)(void *, const unsigned *, size_t, double *);
typedef int (*setR_t)(void *, const unsigned *, size_t, const double *);
typedef int (*getI_t)(void *, const unsigned *, size_t, int *);

typedef struct { doStep_t step; getR_t getR; setR_t setR; getI_t getI, getB; } F;

static int load(const char *path, F *f) {
    void *h = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!h) return -1;
    f->step = (doStep_t)dlsym(h, "fmi2DoStep");
    f->getR = (getR_t)dlsym(h, "fmi2GetReal");
    f->setR = (setR_t)dlsym(h, "fmi2SetReal");
    f->getI = (getI_t)dlsym(h, "fmi2GetInteger");
    f->getB = (getI_t)dlsym(h, "fmi2GetBoolean");
    return 0;
}

/* Component order: 0 trajectory, 1 controller, 2 plant, 3 sensors, 4 fdi.
 * out_vr[c]/n_out[c]: Real outputs of c; plant outputs are q,dq (4) then ddq,x,y.
 * ib_vr/ib_n/ib_bool: Integer/Boolean outputs of sensors and fdi (3 groups).
 * Controller inputs: traj Real outputs 0..5 then plant 0..3; fdi_tau (NULL for fdi_pca): the
 * detector's torque inputs, from the controller's first two outputs. */
long c_loop(void **inst, const char **libs, const unsigned **out_vr, const int *n_out,
            const unsigned *ctrl_in, const unsigned *plant_tau, const unsigned *sens_in, const unsigned *fdi_in,
            const unsigned *fdi_tau, const unsigned **ib_vr, const int *ib_n, const int *ib_comp, const int *ib_bool,
            long n_steps, double h, double *rows, int row_len)
{
    F f[5];
    double y[5][64], u[16];
    int ib[3][64];
    long n;
    int c, i;
    for (c = 0; c < 5; c++) if (load(libs[c], &f[c])) return -1;
    for (n = 0; n <= n_steps; n++) {
        int slow = (n % 10) == 0;
        double t = (double)n * h, *row = rows + (size_t)(n % 1024) * (size_t)row_len;
        int k = 0;
        f[0].getR(inst[0], out_vr[0], (size_t)n_out[0], y[0]);
        f[2].getR(inst[2], out_vr[2], 4, y[2]);
        for (i = 0; i < 6; i++) u[i] = y[0][i];
        for (i = 0; i < 4; i++) u[6 + i] = y[2][i];
        f[1].setR(inst[1], ctrl_in, 10, u);
        f[1].getR(inst[1], out_vr[1], (size_t)n_out[1], y[1]);
        f[2].setR(inst[2], plant_tau, 2, y[1]);
        f[2].getR(inst[2], out_vr[2] + 4, (size_t)n_out[2] - 4, y[2] + 4);
        if (slow) {
            f[3].setR(inst[3], sens_in, 6, y[2]);
            f[3].getR(inst[3], out_vr[3], (size_t)n_out[3], y[3]);
            f[4].setR(inst[4], fdi_in, 6, y[3]);
            if (fdi_tau) f[4].setR(inst[4], fdi_tau, 2, y[1]);   /* fdi_model: the torque command too */
            f[4].getR(inst[4], out_vr[4], (size_t)n_out[4], y[4]);
            for (i = 0; i < 3; i++)
                (ib_bool[i] ? f[ib_comp[i]].getB : f[ib_comp[i]].getI)(inst[ib_comp[i]], ib_vr[i], (size_t)ib_n[i], ib[i]);
        }
        for (c = 0; c < 5; c++) for (i = 0; i < n_out[c]; i++) row[k++] = y[c][i];
        for (c = 0; c < 3; c++) for (i = 0; i < ib_n[c]; i++) row[k++] = ib[c][i];
        if (n == n_steps) break;
        for (c = 0; c < 5; c++) {
            if (c >= 3 && !slow) continue;
            if (f[c].step(inst[c], t, c >= 3 ? 10 * h : h, 1) > 1) return -2 - n;
        }
    }
    return n;
}
