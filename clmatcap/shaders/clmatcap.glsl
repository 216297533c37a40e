/* clmatcap.glsl: shade a screen-space normal with a MatCap decomposition
 * (Zubiaga et al., "MatCap Decomposition for Dynamic Appearance
 * Manipulation", EGSR 2015, section 5), exactly as `clmatcap render` does
 * (kernels/render.cl).  GLSL ES 3.00 (WebGL2, three.js with glslVersion
 * GLSL3); no #version line: the host prepends it.
 *
 * For a unit view-space normal n (+x right, +y up, +z toward the viewer), each
 * component L (index 0 = low, diffuse-like; 1 = high, specular-like) gives
 *
 *   w      = warp(n, mu_L): elevation (1 + mu_L) theta, same azimuth
 *   q      = transpose(Q_L) w       (a light seen at d is seen at Q_L d)
 *   value  = map_L(q), bilinear, both paraboloid halves, no seam
 *   energy = intensity_L * (hsv_edit(alpha0_L) + H_L(theta))   (Fig. 2, m0 = 0)
 *
 * and the colour is value_low * energy_low + value_high * energy_high, in
 * linear light (decoded from sRGB first when clmEncoded is true: the
 * decomposition was made in encoded values).
 *
 * Maps (clmMapLow, clmMapHigh): the 2S x S dual paraboloid map of
 * clmatcap's sidecar (front half left, back half right, white-balanced),
 * optionally with prefiltered roughness levels stacked below it: a texture of
 * 2S x (S * levels) texels, level 0 (the map itself) on top.  Rows are
 * addressed in the OpenGL convention, row 0 at the bottom of the image, as
 * three.js's EXRLoader and a WebGL upload of bottom-up rows deliver them.
 * Any internal format works (RGBA16F, RGBA32F, RGB16F); the shader reads
 * texels with texelFetch and filters itself, so no float-linear extension is
 * needed and the two halves never bleed into each other.
 *
 * Uniforms (arrays of 2: [0] = low, [1] = high):
 *   sampler2D clmMapLow, clmMapHigh   the stacked maps above
 *   float clmMu[2]         warp slope mu of each component (sidecar "mu",
 *                          or mu(nu + delta) after a roughness edit)
 *   float clmLevel[2]      prefiltered blur level; fractional values blend the
 *                          two neighbouring levels (an approximation: only
 *                          whole levels equal `render` with that roughness edit)
 *   mat3  clmRotation[2]   light rotation Q (a light seen at d is seen at Q d)
 *   vec3  clmAlpha0[2]     base colour alpha0, linear RGB (sidecar "base_color")
 *   vec3  clmHsv[2]        (hue degrees added, saturation scale, value scale),
 *                          the `color` edit; (0, 1, 1) leaves alpha0 as it is
 *   float clmIntensity[2]  the `intensity` edit's scale (1: none)
 *   vec4  clmSilhouette[2] (on, theta0 radians, m1, alpha1): the Hermite
 *                          silhouette term of Fig. 2; on = 0 disables it
 *   bool  clmEncoded       sidecar working_space == "encoded"
 *
 * Entry points:
 *   vec3 clmatcapShade(vec3 n)                       linear RGB of unit normal n
 *   bool clmatcapSphereNormal(vec2 frag, vec3 disk, float frameHeight, out vec3 n)
 *        the sphere's normal at window coordinates frag (gl_FragCoord.xy) for
 *        the disk (cx, cy, r) in image pixels (row 0 at the top, as clmatcap's
 *        Disk) of a frame frameHeight pixels high; false outside the disk
 *   vec3 clmatcapEncodeSrgb(vec3 linear)             the exact sRGB curve
 */

uniform highp sampler2D clmMapLow;
uniform highp sampler2D clmMapHigh;
uniform float clmMu[2];
uniform float clmLevel[2];
uniform mat3 clmRotation[2];
uniform vec3 clmAlpha0[2];
uniform vec3 clmHsv[2];
uniform float clmIntensity[2];
uniform vec4 clmSilhouette[2];
uniform bool clmEncoded;

const float CLM_PI = 3.14159265358979323846;

/* warp with slope mu; elevation from atan (acos loses precision near the pole) */
vec3 clmWarp(vec3 n, float mu, out float theta)
{
    float rho = sqrt(n.x * n.x + n.y * n.y);
    theta = atan(rho, n.z);
    float tw = (1.0 + mu) * theta;
    float cp = rho > 0.0 ? n.x / rho : 1.0;
    float sp = rho > 0.0 ? n.y / rho : 0.0;
    return vec3(sin(tw) * cp, sin(tw) * sp, cos(tw));
}

/* texel (ix, iy) of one half of one level, clamped to that half; iy = 0 is the map's top row */
vec3 clmTexel(highp sampler2D map, int size, int offset, int row0, int ix, int iy)
{
    ix = clamp(ix, 0, size - 1);
    iy = clamp(iy, 0, size - 1);
    int height = textureSize(map, 0).y;
    return texelFetch(map, ivec2(ix + offset, height - 1 - (row0 + iy)), 0).rgb;
}

/* seamless bilinear lookup of direction d in level `level` (render.cl: lookup) */
vec3 clmLookupLevel(highp sampler2D map, int size, int level, vec3 d)
{
    bool front = d.z >= 0.0;
    float denom = front ? 1.0 + d.z : 1.0 - d.z;
    float fs = float(size);
    float x = (d.x / denom + 1.0) * 0.5 * fs - 0.5;
    float y = (1.0 - d.y / denom) * 0.5 * fs - 0.5;
    float xf = floor(x), yf = floor(y);
    float fx = x - xf, fy = y - yf;
    int x0 = int(xf), y0 = int(yf);
    int offset = front ? 0 : size;
    int row0 = level * size;
    vec3 a = clmTexel(map, size, offset, row0, x0, y0);
    vec3 b = clmTexel(map, size, offset, row0, x0 + 1, y0);
    vec3 c = clmTexel(map, size, offset, row0, x0, y0 + 1);
    vec3 e = clmTexel(map, size, offset, row0, x0 + 1, y0 + 1);
    vec3 top = a * (1.0 - fx) + b * fx;
    vec3 bottom = c * (1.0 - fx) + e * fx;
    return top * (1.0 - fy) + bottom * fy;
}

vec3 clmLookup(highp sampler2D map, float level, vec3 d)
{
    ivec2 dims = textureSize(map, 0);
    int size = dims.x / 2;
    int levels = max(1, dims.y / size);
    float l = clamp(level, 0.0, float(levels - 1));
    int l0 = int(floor(l));
    float f = l - float(l0);
    vec3 v = clmLookupLevel(map, size, l0, d);
    if (f > 0.0) {
        v = v * (1.0 - f) + clmLookupLevel(map, size, min(l0 + 1, levels - 1), d) * f;
    }
    return v;
}

/* The Hermite silhouette function of Fig. 2: 0 up to theta0, then the cubic
 * from (theta0, 0, slope 0) to (pi/2, alpha1, slope m1). */
float clmHermite(float theta, float theta0, float m1, float alpha1)
{
    float span = 0.5 * CLM_PI - theta0;
    if (theta <= theta0 || span <= 0.0) return 0.0;
    float t = min((theta - theta0) / span, 1.0);
    float t2 = t * t, t3 = t2 * t;
    return alpha1 * (3.0 * t2 - 2.0 * t3) + m1 * span * (t3 - t2);
}

/* Python's colorsys.rgb_to_hsv / hsv_to_rgb, h in [0, 1) */
vec3 clmRgbToHsv(vec3 c)
{
    float maxc = max(c.r, max(c.g, c.b));
    float minc = min(c.r, min(c.g, c.b));
    if (maxc == minc) return vec3(0.0, 0.0, maxc);
    float range = maxc - minc;
    float s = range / maxc;
    float rc = (maxc - c.r) / range, gc = (maxc - c.g) / range, bc = (maxc - c.b) / range;
    float h;
    if (c.r == maxc) h = bc - gc;
    else if (c.g == maxc) h = 2.0 + rc - bc;
    else h = 4.0 + gc - rc;
    h = h / 6.0;
    return vec3(h - floor(h), s, maxc);
}

vec3 clmHsvToRgb(vec3 hsv)
{
    float h = hsv.x, s = hsv.y, v = hsv.z;
    if (s == 0.0) return vec3(v);
    float i = floor(h * 6.0);
    float f = h * 6.0 - i;
    float p = v * (1.0 - s), q = v * (1.0 - s * f), t = v * (1.0 - s * (1.0 - f));
    int k = int(i) - 6 * (int(i) / 6);
    if (k == 0) return vec3(v, t, p);
    if (k == 1) return vec3(q, v, p);
    if (k == 2) return vec3(p, v, t);
    if (k == 3) return vec3(p, q, v);
    if (k == 4) return vec3(t, p, v);
    return vec3(v, p, q);
}

/* the `color` edit: hue added (degrees), saturation scaled and clipped to 1, value scaled */
vec3 clmEditColor(vec3 alpha0, vec3 edit)
{
    if (edit == vec3(0.0, 1.0, 1.0)) return alpha0;
    vec3 hsv = clmRgbToHsv(max(alpha0, vec3(0.0)));
    float h = hsv.x + edit.x / 360.0;
    hsv.x = h - floor(h);
    hsv.y = min(1.0, hsv.y * edit.y);
    hsv.z = hsv.z * edit.z;
    return clmHsvToRgb(hsv);
}

vec3 clmShadeLayer(highp sampler2D map, int i, vec3 n)
{
    float theta;
    vec3 w = clmWarp(n, clmMu[i], theta);
    vec3 q = transpose(clmRotation[i]) * w;
    vec4 sil = clmSilhouette[i];
    float h = sil.x > 0.0 ? clmHermite(theta, sil.y, sil.z, sil.w) : 0.0;
    vec3 energy = (clmEditColor(clmAlpha0[i], clmHsv[i]) + vec3(h)) * clmIntensity[i];
    return clmLookup(map, clmLevel[i], q) * energy;
}

vec3 clmDecodeSrgb(vec3 c)
{
    vec3 a = abs(c);
    vec3 lin = mix(a / 12.92, pow((a + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), a));
    return sign(c) * lin;
}

vec3 clmatcapEncodeSrgb(vec3 c)
{
    vec3 a = max(c, vec3(0.0));
    return mix(a * 12.92, 1.055 * pow(a, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), a));
}

vec3 clmatcapShade(vec3 n)
{
    n = normalize(n);
    vec3 c = clmShadeLayer(clmMapLow, 0, n) + clmShadeLayer(clmMapHigh, 1, n);
    return clmEncoded ? clmDecodeSrgb(max(c, vec3(0.0))) : c;
}

/* Sphere normal at window coordinates frag (origin bottom-left, pixel centres
 * at .5) of a frame frameHeight pixels high, for the disk (cx, cy, r) given in
 * image pixels with row 0 at the top (clmatcap's Disk). */
bool clmatcapSphereNormal(vec2 frag, vec3 disk, float frameHeight, out vec3 n)
{
    float u = (frag.x - disk.x) / disk.z;
    float v = (disk.y - (frameHeight - frag.y)) / disk.z;
    float rho2 = u * u + v * v;
    n = vec3(0.0, 0.0, 1.0);
    if (!(rho2 < 1.0)) return false;
    n = vec3(u, v, sqrt(1.0 - rho2));
    return true;
}
