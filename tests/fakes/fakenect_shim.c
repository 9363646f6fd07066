/* Preload shim for Debian's libfreenect 0.5.3 fakenect.
 *
 * libfreenect_sync.so.0.5 (which the Python binding links) references
 * freenect_camera_to_world, but the 0.5.3 fakenect replacement libfreenect.so.0.5 does not
 * define it, so `import freenect` fails with "undefined symbol" (libfreenect issue #509).
 * This defines the symbol with libfreenect's nominal geometry:
 * factor = 2 * ref_pixel_size * wz / ref_dist (0.1042 mm, 120 mm), image centre (320, 240).
 * Build: gcc -shared -fPIC -O2 -o libfakenect_shim.so fakenect_shim.c
 */
typedef struct _freenect_device freenect_device;

void freenect_camera_to_world(freenect_device *dev, int cx, int cy, int wz,
                              double *wx, double *wy)
{
    const double factor = 2.0 * 0.1042 * (double)wz / 120.0;
    (void)dev;
    if (wx)
        *wx = (double)(cx - 320) * factor;
    if (wy)
        *wy = (double)(cy - 240) * factor;
}
