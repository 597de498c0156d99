// gradmesh viewer: draws a gradient mesh exactly on a WebGL2 canvas.
//
// Each face is drawn as triangles of its loop carrying the face's corner
// range; the fragment shader evaluates the mesh's interpolant at the pixel
// (CMV from the corners' colours and gradients, or mean value / Wachspress
// coordinates) from float textures, following gradmesh/coords: CMV by the
// closed-form edge moments near an edge and Gauss-Legendre quadrature far
// from it, in a frame centred on the pixel and scaled by the farthest corner.
//
//   import { loadMesh, MeshViewer, mountPage } from "./gradmesh.js";
//   const mesh = await loadMesh("photo.gmz");        // URL, ArrayBuffer or Uint8Array
//   const viewer = new MeshViewer(canvas, mesh);     // throws ViewerError without WebGL2
//   viewer.setView({ zoom: 2, cx: 100, cy: 80 });    // device px per image px, view centre
//
// Canvas pixel (i, j) shows the image point x = cx + (i + 0.5 - Wc / 2) / zoom,
// y = cy + (j + 0.5 - Hc / 2) / zoom (Wc x Hc: the canvas in device pixels).

import { decodeMesh, MeshError } from "./gmz.js";

export { decodeMesh, MeshError };

export class ViewerError extends Error {
  constructor(message) {
    super(message);
    this.name = "ViewerError";
  }
}

/** A mesh from a URL (fetched), an ArrayBuffer or a Uint8Array, .gmz or JSON. */
export async function loadMesh(source) {
  if (typeof source === "string" || source instanceof URL) {
    const r = await fetch(source);
    if (!r.ok) throw new MeshError(`cannot fetch ${source}: HTTP ${r.status}`);
    source = await r.arrayBuffer();
  }
  return decodeMesh(source);
}

const TEX_BITS = 11; // data textures are 2^11 texels wide
const TEX_W = 1 << TEX_BITS;
const KINDS = { cmv: 0, mv: 1, wachspress: 2 };

// ---------------------------------------------------------------------------
// Shaders

const FACE_VS = `#version 300 es
in vec2 aPos;
in vec2 aRef;
in ivec2 aFace;
uniform vec2 uCenter;
uniform vec2 uScale;
flat out vec2 vRef;
flat out ivec2 vFace;
void main() {
  vRef = aRef;
  vFace = aFace;
  gl_Position = vec4((aPos - uCenter) * uScale, 0.0, 1.0);
}`;

// The face shader for one interpolant (KIND: 0 CMV, 1 mean value, 2
// Wachspress) and faces of at most MAXN corners: each pixel loads its face's
// corners into local arrays once (a texel each, then a colour and gradient
// texel per node), like cmv_point's per-edge scratch.
//
// SNAP: relative distance (to the farthest corner) within which a point takes
// the boundary data of a vertex or edge; float32 needs far more than the
// float64 kernels' 1e-14.  FAR*: Gauss-Legendre beyond these many edge
// lengths (10, 8, 6 nodes), each where its quadrature error is below
// float32 rounding (1e-11 at the switch), since the closed form's
// cancellation grows with the distance (float64 keeps it up to 3 lengths).
function faceShader(kind, maxn) {
  return `#version 300 es
#define KIND ${kind}
#define MAXN ${maxn}
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D uCorners;
uniform sampler2D uNodes;
uniform sampler2D uFaces;
uniform int uChannels;
uniform bool uRaw;
uniform vec2 uCenter;    // the view centre in float32 ...
uniform vec2 uCenterLo;  // ... and what float32 rounded off
uniform vec2 uHalf;      // half the canvas, device pixels
uniform float uZoom;
flat in vec2 vRef;       // the face's reference point (float32)
flat in ivec2 vFace;     // its first corner and corner count
out vec4 outColor;

const float SNAP = 1e-6;

ivec2 texAt(int i) { return ivec2(i & ${TEX_W - 1}, i >> ${TEX_BITS}); }
vec4 nodeColor(int v) { return texelFetch(uNodes, texAt(3 * v), 0); }
vec4 nodeGx(int v) { return texelFetch(uNodes, texAt(3 * v + 1), 0); }
vec4 nodeGy(int v) { return texelFetch(uNodes, texAt(3 * v + 2), 0); }

int N;            // corners
float R;          // distance to the farthest corner
vec2 U[MAXN];     // (corner - pixel) / R
float RAD[MAXN];  // |U|
float IRAD[MAXN]; // 1 / |U|
int NODE[MAXN];
int NEXT[MAXN];   // the face across edge i (-1 on the image border)
float WF[MAXN];   // weight of each corner's colour ...
vec2 WG[MAXN];    // ... and of its gradient (d/dx, d/dy)

// _local_frame: centred on the pixel, scaled by the farthest corner.
void loadFace(int first, int n, vec2 v) {
  N = n;
  float r2 = 0.0;
  for (int i = 0; i < N; i++) {
    vec4 t = texelFetch(uCorners, texAt(first + i), 0);
    U[i] = t.xy - v;
    NODE[i] = int(t.z);
    NEXT[i] = int(t.w);
    r2 = max(r2, dot(U[i], U[i]));
  }
  R = sqrt(r2);
  float iR = 1.0 / R;
  for (int i = 0; i < N; i++) {
    U[i] *= iR;
    RAD[i] = sqrt(dot(U[i], U[i]));
    IRAD[i] = 1.0 / RAD[i];
  }
}

// The rasterizer snaps vertices to its sub-pixel grid, so a pixel centre
// that close to an edge may come with the face on the other side, whose interpolant continued past the edge differs
// by the distance times the jump in the normal derivative.  The pixel goes
// to the face that contains it, as in gradmesh.raster: -1 if it is inside
// (or within EDGE of the boundary, relative to R), else the edge it is
// nearest, beyond which it lies.
const float EDGE = 2e-6;
int outsideEdge() {
  bool odd = false;
  for (int i = 0; i < N; i++) {
    vec2 a = U[i], b = U[i + 1 < N ? i + 1 : 0];
    if ((a.y > 0.0) != (b.y > 0.0) && a.x - a.y * (b.x - a.x) / (b.y - a.y) > 0.0) odd = !odd;
  }
  if (odd) return -1;
  int best = 0;
  float d2 = 1e30;
  for (int i = 0; i < N; i++) {
    vec2 a = U[i], e = U[i + 1 < N ? i + 1 : 0] - a;
    vec2 p = a + clamp(-dot(a, e) / dot(e, e), 0.0, 1.0) * e;  // nearest point to the pixel
    if (dot(p, p) < d2) {
      best = i;
      d2 = dot(p, p);
    }
  }
  return d2 <= EDGE * EDGE ? -1 : best;
}

vec4 shade() {
  vec4 c = vec4(0.0);
  for (int i = 0; i < N; i++) {
    c += WF[i] * nodeColor(NODE[i]);
#if KIND == 0
    c += WG[i].x * nodeGx(NODE[i]) + WG[i].y * nodeGy(NODE[i]);
#endif
  }
  return c;
}

#if KIND == 0
// ---- CMV (gradmesh/coords/_cmv_kernels.py: cmv_point) -----------------------
const float FAR = 1.0;
const float FAR8 = 1.5;
const float FAR6 = 3.0;
const float THIRD = 1.0 / 3.0;
const float GX10[10] = float[10](0.0130467357, 0.0674683167, 0.160295216, 0.283302303,
  0.425562831, 0.574437169, 0.716697697, 0.839704784, 0.932531683, 0.986953264);
const float GW10[10] = float[10](0.0333356722, 0.0747256746, 0.109543181, 0.13463336,
  0.147762112, 0.147762112, 0.13463336, 0.109543181, 0.0747256746, 0.0333356722);
const float GX8[8] = float[8](0.0198550718, 0.101666761, 0.237233795, 0.408282679,
  0.591717321, 0.762766205, 0.898333239, 0.980144928);
const float GW8[8] = float[8](0.0506142681, 0.111190517, 0.156853323, 0.181341892,
  0.181341892, 0.156853323, 0.111190517, 0.0506142681);
const float GX6[6] = float[6](0.0337652429, 0.169395307, 0.380690407, 0.619309593,
  0.830604693, 0.966234757);
const float GW6[6] = float[6](0.0856622462, 0.180380787, 0.233956967, 0.233956967,
  0.180380787, 0.0856622462);

// Per edge, as walked from the end nearer the pixel: start, length, omega,
// K0 = T0, (T1, T2, T3), direction of the walk, outward normal, reversed.
float ES0[MAXN];
float EL[MAXN];
float EW[MAXN];
float EK0[MAXN];
vec3 ET[MAXN];
vec2 ETAU[MAXN];
vec2 ENRM[MAXN];
bool EREV[MAXN];

// One Gauss-Legendre node of the far-field moments.
void glNode(float t, float g, float s0, float L, float w, inout vec3 K, inout vec3 T) {
  float s = s0 + L * t;
  float rr = s * s + w * w;
  float wq = g * L * w / (rr * rr * sqrt(rr));
  K += wq * vec3(1.0, s, s * s);
  T += wq * vec3(t, t * t, t * t * t);
}

// _edge_moments: K = (K0, K1, K2) sigma moments, T = (T1, T2, T3) t moments.
void edgeMoments(float s0, float s1, float w, float r0, float r1, float i0, float i1,
                 out vec3 K, out vec3 T) {
  float L = s1 - s0;
  float w2 = w * w;
  bool same = s0 * s1 > 0.0;
  float dseg = same ? min(r0, r1) : abs(w);
  K = vec3(0.0);
  T = vec3(0.0);
  if (dseg > FAR * L) {
    if (dseg > FAR6 * L) {
      for (int q = 0; q < 6; q++) glNode(GX6[q], GW6[q], s0, L, w, K, T);
    } else if (dseg > FAR8 * L) {
      for (int q = 0; q < 8; q++) glNode(GX8[q], GW8[q], s0, L, w, K, T);
    } else {
      for (int q = 0; q < 10; q++) glNode(GX10[q], GW10[q], s0, L, w, K, T);
    }
    return;
  }
  float sa = s0 * i0;
  float sb = s1 * i1;
  float ds, om;
  if (same) {
    ds = L * (s1 + s0) / ((s1 * r0 + s0 * r1) * r0 * r1);
    om = 0.5 * (i0 * i0 + i1 * i1 + w2 * ds * ds);
  } else {
    float iw2 = 1.0 / w2;
    ds = (sb - sa) * iw2;
    om = (1.0 - sa * sb) * iw2;
  }
  float K0 = w * ds * (i0 * i0 + i1 * i1 + om) * THIRD;
  float K2 = w * ds * (sa * sa + sa * sb + sb * sb) * THIRD;
  float dr = L * (s1 + s0) / (r0 + r1);
  float ii = i0 * i1;
  float K1 = w * dr * (r1 * r1 + r0 * r1 + r0 * r0) * ii * ii * ii * THIRD;
  float cd = abs(w) * dr * ii;
  float sq = sa * sa + sb * sb;
  float K3 = w * dr * ii * (sq + 0.5 * (sq + cd * cd)) * THIRD;
  float iL = 1.0 / L;
  float b = s0;
  K = vec3(K0, K1, K2);
  T = vec3((K1 - b * K0) * iL, (K2 - 2.0 * b * K1 + b * b * K0) * iL * iL,
           (K3 - 3.0 * b * K2 + 3.0 * b * b * K1 - b * b * b * K0) * iL * iL * iL);
}

// _first_row_inverse: first row of the inverse of the symmetric A, after
// scaling to unit diagonal, by elimination with partial pivoting.
vec3 firstRowInverse(float A00, float A01, float A02, float A11, float A12, float A22) {
  float d0 = 1.0 / sqrt(abs(A00));
  float d1 = 1.0 / sqrt(abs(A11));
  float d2 = 1.0 / sqrt(abs(A22));
  float B01 = A01 * d0 * d1;
  float B02 = A02 * d0 * d2;
  float B12 = A12 * d1 * d2;
  vec4 r0 = vec4(A00 * d0 * d0, B01, B02, d0);
  vec4 r1 = vec4(B01, A11 * d1 * d1, B12, 0.0);
  vec4 r2 = vec4(B02, B12, A22 * d2 * d2, 0.0);
  vec4 t;
  if (abs(r1.x) > abs(r0.x)) { t = r0; r0 = r1; r1 = t; }
  if (abs(r2.x) > abs(r0.x)) { t = r0; r0 = r2; r2 = t; }
  r1 -= (r1.x / r0.x) * r0;
  r2 -= (r2.x / r0.x) * r0;
  if (abs(r2.y) > abs(r1.y)) { t = r1; r1 = r2; r2 = t; }
  float f = r2.y / r1.y;
  float y2 = (r2.w - f * r1.w) / (r2.z - f * r1.z);
  float y1 = (r1.w - r1.z * y2) / r1.y;
  float y0 = (r0.w - r0.y * y1 - r0.z * y2) / r0.x;
  return vec3(y0 * d0, y1 * d1, y2 * d2);
}

// _boundary: the edge's cubic Hermite at parameter t of edge (i, j).
vec4 boundaryValue(int i, int j, float t) {
  vec2 e = U[j] - U[i];
  vec2 tau = normalize(e);
  float L = length(e) * R;
  int vi = NODE[i];
  int vj = NODE[j];
  float t2 = t * t;
  float t3 = t2 * t;
  return (1.0 - 3.0 * t2 + 2.0 * t3) * nodeColor(vi) + (3.0 * t2 - 2.0 * t3) * nodeColor(vj)
       + L * (t - 2.0 * t2 + t3) * (nodeGx(vi) * tau.x + nodeGy(vi) * tau.y)
       - L * (t2 - t3) * (nodeGx(vj) * tau.x + nodeGy(vj) * tau.y);
}

vec4 interpolant() {
  float A00 = 0.0, A01 = 0.0, A02 = 0.0, A11 = 0.0, A12 = 0.0, A22 = 0.0;
  for (int i = 0; i < N; i++) {
    int j = i + 1 < N ? i + 1 : 0;
    vec2 tau = normalize(U[j] - U[i]);
    vec2 nrm = vec2(tau.y, -tau.x);
    float s0 = dot(U[i], tau);
    float s1 = dot(U[j], tau);
    float d0 = RAD[i] * RAD[i];
    float d1 = RAD[j] * RAD[j];
    // omega from the nearer end: exact to that end's rounding.
    float w = d0 <= d1 ? dot(U[i], nrm) : dot(U[j], nrm);
    if (d0 <= SNAP * SNAP) return nodeColor(NODE[i]);
    if (d1 <= SNAP * SNAP) return nodeColor(NODE[j]);
    if (abs(w) <= SNAP && s0 < 0.0 && 0.0 < s1) return boundaryValue(i, j, -s0 / (s1 - s0));
    // Walk the edge from the end nearer the pixel (see cmv_point).
    bool rev = d1 < d0;
    vec3 K, T;
    float a0 = rev ? -s1 : s0;
    edgeMoments(a0, rev ? -s0 : s1, w, rev ? RAD[j] : RAD[i], rev ? RAD[i] : RAD[j],
                rev ? IRAD[j] : IRAD[i], rev ? IRAD[i] : IRAD[j], K, T);
    tau = rev ? -tau : tau;
    ES0[i] = a0;
    EL[i] = s1 - s0;
    EW[i] = w;
    EK0[i] = K.x;
    ET[i] = T;
    ETAU[i] = tau;
    ENRM[i] = nrm;
    EREV[i] = rev;
    // int u dmu and int u u^T dmu in the global frame.
    float tx = tau.x, ty = tau.y, nx = nrm.x, ny = nrm.y;
    float wK1 = w * K.y;
    float w2K0 = w * w * K.x;
    A00 += 6.0 * K.x;
    A01 += 3.0 * (tx * K.y + w * nx * K.x);
    A02 += 3.0 * (ty * K.y + w * ny * K.x);
    A11 += 2.0 * (tx * tx * K.z + 2.0 * tx * nx * wK1 + nx * nx * w2K0);
    A12 += 2.0 * (tx * ty * K.z + (tx * ny + ty * nx) * wK1 + nx * ny * w2K0);
    A22 += 2.0 * (ty * ty * K.z + 2.0 * ty * ny * wK1 + ny * ny * w2K0);
  }
  vec3 rho = firstRowInverse(A00, A01, A02, A11, A12, A22);
  for (int i = 0; i < N; i++) {
    WF[i] = 0.0;
    WG[i] = vec2(0.0);
  }
  for (int i = 0; i < N; i++) {
    int j = i + 1 < N ? i + 1 : 0;
    // _edge_coefficients: value, derivative along the walk and normal
    // derivative coefficients at the walk's start (s) and end (e).
    float w = EW[i], s0 = ES0[i], L = EL[i];
    float rt = dot(rho.yz, ETAU[i]);
    float rn = dot(rho.yz, ENRM[i]);
    float l0 = 3.0 * rho.x + rn * w + rt * s0;
    float l1 = rt * L;
    float r3 = 3.0 * rho.x;
    float be = s0 / L;
    float T0 = EK0[i], T1 = ET[i].x, T2 = ET[i].y, T3 = ET[i].z;
    float P0 = l0 * T0 + l1 * T1;
    float P1 = l0 * T1 + l1 * T2;
    float P2 = l0 * T2 + l1 * T3;
    float F0 = r3 * T0, F1 = r3 * T1, F2 = r3 * T2, F3 = r3 * T3;
    float vs = 3.0 * P0 + 6.0 * be * P1 - (3.0 + 6.0 * be) * P2 - F0 + 3.0 * F2 - 2.0 * F3;
    float ve = -6.0 * be * P1 + (3.0 + 6.0 * be) * P2 - 3.0 * F2 + 2.0 * F3;
    float ds = L * (-be * P0 + (2.0 + 4.0 * be) * P1 - (2.0 + 3.0 * be) * P2 - F1 + 2.0 * F2 - F3);
    float de = L * (-2.0 * be * P1 + (1.0 + 3.0 * be) * P2 - F2 + F3);
    float hs = -w * (P0 - P1);
    float he = -w * P1;
    int a = EREV[i] ? j : i;  // the walk's start
    int b = EREV[i] ? i : j;
    // Derivative data carry a length unit: the scaling by R comes back.
    WF[a] += vs;
    WF[b] += ve;
    WG[a] += R * (ds * ETAU[i] + hs * ENRM[i]);
    WG[b] += R * (he * ENRM[i] - de * ETAU[i]);
  }
  return shade();
}

#elif KIND == 1
// ---- Mean value (mean_value_point) ------------------------------------------
vec4 interpolant() {
  for (int i = 0; i < N; i++) {
    if (RAD[i] <= SNAP) return nodeColor(NODE[i]);
  }
  for (int i = 0; i < N; i++) {
    int j = i + 1 < N ? i + 1 : 0;
    float cr = U[i].x * U[j].y - U[i].y * U[j].x;
    float dt = dot(U[i], U[j]);
    if (dt < 0.0 && abs(cr) <= SNAP * length(U[j] - U[i])) {
      // On the edge: mean value coordinates are linear there.
      float t = RAD[i] / (RAD[i] + RAD[j]);
      return (1.0 - t) * nodeColor(NODE[i]) + t * nodeColor(NODE[j]);
    }
    // tan(alpha/2) in the form that does not cancel for small or
    // near-straight angles (kept in WG[i].x until the weights are formed).
    float rr = RAD[i] * RAD[j];
    WG[i].x = dt >= 0.0 ? cr / (rr + dt) : (rr - dt) / cr;
  }
  float s = 0.0;
  for (int i = 0; i < N; i++) {
    int h = i > 0 ? i - 1 : N - 1;
    WF[i] = (WG[h].x + WG[i].x) / RAD[i];
    s += WF[i];
  }
  float inv = 1.0 / s;
  for (int i = 0; i < N; i++) WF[i] *= inv;
  return shade();
}

#else
// ---- Wachspress (wachspress_point, product form) ----------------------------
float PRE[MAXN + 1];
float SUF[MAXN + 1];

float cross2(vec2 a, vec2 b) { return a.x * b.y - a.y * b.x; }

vec4 interpolant() {
  // w_i = C_i prod_{j != i-1, i} A_j: no division by the triangle areas A_j,
  // so a point on edge j gets the linear edge coordinates unaided.
  PRE[0] = 1.0;
  for (int j = 0; j < N; j++) PRE[j + 1] = PRE[j] * cross2(U[j], U[j + 1 < N ? j + 1 : 0]);
  SUF[N] = 1.0;
  for (int j = N - 1; j >= 0; j--) SUF[j] = SUF[j + 1] * cross2(U[j], U[j + 1 < N ? j + 1 : 0]);
  float s = 0.0;
  for (int i = 0; i < N; i++) {
    int h = i > 0 ? i - 1 : N - 1;
    int j = i + 1 < N ? i + 1 : 0;
    float w;
    if (i == 0) {
      w = 1.0;
      for (int m = 1; m < N - 1; m++) w *= cross2(U[m], U[m + 1]);
    } else {
      w = PRE[i - 1] * SUF[i + 1];
    }
    w *= cross2(U[i] - U[h], U[j] - U[i]);  // the corner area C_i (scaled by 1/R^2)
    WF[i] = w;
    s += w;
  }
  float inv = 1.0 / s;
  for (int i = 0; i < N; i++) WF[i] *= inv;
  return shade();
}
#endif

void main() {
  // The pixel centre relative to the face's reference point, from the exact
  // pixel mapping (interpolated varyings inherit the rasterizer's sub-pixel
  // snapping of the vertices: 0.02 px off in SwiftShader).
  vec2 v = (uCenter - vRef) + uCenterLo
         + vec2(gl_FragCoord.x - uHalf.x, uHalf.y - gl_FragCoord.y) / uZoom;
  loadFace(vFace.x, vFace.y, v);
  // Walk to the face containing the pixel (a step or two, near a vertex).
  vec2 ref = vRef;
  for (int step = 0; step < 4; step++) {
    int e = outsideEdge();
    if (e < 0 || NEXT[e] < 0) break;
    vec4 f = texelFetch(uFaces, texAt(NEXT[e]), 0);  // first corner, count, reference point
    v += ref - f.zw;
    ref = f.zw;
    loadFace(int(f.x), int(f.y), v);
  }
  vec4 c = interpolant();
  if (uRaw) {
    outColor = c;
    return;
  }
  c = clamp(c, 0.0, 1.0);
  // Gray (+ alpha) or RGB (+ alpha); alpha composited over a checkerboard
  // of 8-device-pixel squares, 0.6 and 0.9 gray.
  vec3 rgb = uChannels <= 2 ? c.xxx : c.xyz;
  float alpha = uChannels == 2 ? c.y : uChannels == 4 ? c.w : 1.0;
  ivec2 cell = ivec2(gl_FragCoord.xy) >> 3;
  float bg = ((cell.x + cell.y) & 1) == 0 ? 0.9 : 0.6;
  outColor = vec4(alpha * rgb + (1.0 - alpha) * bg, 1.0);
}`;
}

const WIRE_VS = `#version 300 es
in vec2 aPos;
uniform vec2 uCenter;
uniform vec2 uScale;
uniform float uPointSize;
void main() {
  gl_Position = vec4((aPos - uCenter) * uScale, 0.0, 1.0);
  gl_PointSize = uPointSize;
}`;

const WIRE_FS = `#version 300 es
precision mediump float;
uniform vec4 uColor;
out vec4 outColor;
void main() { outColor = uColor; }`;

// ---------------------------------------------------------------------------
// Geometry: ear clipping of each face loop (faces are simple polygons with
// positive shoelace area, possibly non-convex, with 180-degree corners).

function cross(ax, ay, bx, by, cx, cy) {
  return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax);
}

function triangulate(xs, ys, out, base) {
  const idx = xs.map((_, i) => i);
  let guard = 0;
  while (idx.length > 3 && guard++ < 4 * xs.length * xs.length) {
    let clipped = false;
    for (let k = 0; k < idx.length; k++) {
      const a = idx[(k + idx.length - 1) % idx.length], b = idx[k], c = idx[(k + 1) % idx.length];
      if (cross(xs[a], ys[a], xs[b], ys[b], xs[c], ys[c]) <= 0) continue; // reflex or straight
      let inside = false;
      for (const p of idx) {
        if (p === a || p === b || p === c) continue;
        if (cross(xs[a], ys[a], xs[b], ys[b], xs[p], ys[p]) >= 0 &&
            cross(xs[b], ys[b], xs[c], ys[c], xs[p], ys[p]) >= 0 &&
            cross(xs[c], ys[c], xs[a], ys[a], xs[p], ys[p]) >= 0) { inside = true; break; }
      }
      if (inside) continue;
      out.push(base + a, base + b, base + c);
      idx.splice(k, 1);
      clipped = true;
      break;
    }
    if (!clipped) break; // rounding: finish with a fan
  }
  for (let k = 1; k + 1 < idx.length; k++) out.push(base + idx[0], base + idx[k], base + idx[k + 1]);
}

function compile(gl, vs, fs) {
  const prog = gl.createProgram();
  for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const sh = gl.createShader(type);
    gl.shaderSource(sh, src);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) {
      throw new ViewerError(`shader does not compile: ${gl.getShaderInfoLog(sh)}`);
    }
    gl.attachShader(prog, sh);
  }
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) {
    throw new ViewerError(`shaders do not link: ${gl.getProgramInfoLog(prog)}`);
  }
  return prog;
}

function dataTexture(gl, data, texels) {
  const rows = Math.max(1, Math.ceil(texels / TEX_W));
  if (rows > gl.getParameter(gl.MAX_TEXTURE_SIZE)) {
    throw new ViewerError("the mesh is too large for this GPU's textures");
  }
  const full = new Float32Array(TEX_W * rows * 4);
  full.set(data);
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, TEX_W, rows, 0, gl.RGBA, gl.FLOAT, full);
  return tex;
}

// ---------------------------------------------------------------------------

/** Draws one mesh on a canvas; the view is set by setView, drawn on the next frame. */
export class MeshViewer {
  constructor(canvas, mesh, { wireframe = false } = {}) {
    const k = mesh.channels.length;
    if (k < 1 || k > 4) {
      throw new ViewerError(`the viewer draws meshes of 1 to 4 channels, this one has ${k}`);
    }
    const gl = canvas.getContext("webgl2", { antialias: false, alpha: false, depth: false,
                                             preserveDrawingBuffer: true });
    if (!gl) throw new ViewerError("this browser has no WebGL2, which the gradmesh viewer needs");
    this.canvas = canvas;
    this.gl = gl;
    this.mesh = mesh;
    this.wireframe = wireframe;
    this.view = this.homeView();
    this.onDraw = null;
    this.frames = 0; // frames drawn, for scripts that wait for a redraw
    this._pending = false;
    this._build();
  }

  _build() {
    const { gl, mesh } = this;
    const { positions: P, faceOffsets: off, faceNodes: nodes, colors, gradients } = mesh;
    const over = mesh.overrideCorners || new Int32Array(0);
    const k = mesh.channels.length;
    const F = off.length - 1;
    const nc = off[F];
    if (nc >= 2 ** 24 || F >= 2 ** 24 || 3 * (P.length / 2 + over.length) >= 2 ** 24) {
      throw new ViewerError("the mesh has too many corners for the viewer");
    }
    // Per corner: position relative to its face's reference point (the box
    // centre rounded to float32; the difference taken in float64, so the
    // shader's float32 sees small numbers), the row of its data: its node's,
    // or a torn mesh's corner override's (after the nodes).
    const corners = new Float32Array(4 * nc);
    const pos = new Float32Array(2 * nc);
    const ref = new Float32Array(2 * nc);
    const face = new Int32Array(2 * nc);
    const tris = [];
    const faceData = new Float32Array(4 * F);
    // The face across each edge (a node pair has one or two faces): per pair
    // the sum of (face + 1) over its faces, so the other face is that sum
    // minus (this face + 1), minus 1; -1 on the border.
    const n = P.length / 2;
    const data = Int32Array.from(nodes);
    over.forEach((c, m) => { data[c] = n + m; });
    const edgeKey = (c, f) => {
      const a = nodes[c], b = nodes[c + 1 < off[f + 1] ? c + 1 : off[f]];
      return Math.min(a, b) * n + Math.max(a, b);
    };
    const users = new Map();
    for (let f = 0; f < F; f++) {
      for (let c = off[f]; c < off[f + 1]; c++) {
        users.set(edgeKey(c, f), (users.get(edgeKey(c, f)) || 0) + f + 1);
      }
    }
    for (let f = 0; f < F; f++) {
      const a = off[f], b = off[f + 1];
      const xs = [], ys = [];
      for (let c = a; c < b; c++) {
        xs.push(P[2 * nodes[c]]);
        ys.push(P[2 * nodes[c] + 1]);
      }
      const rx = Math.fround(0.5 * (Math.min(...xs) + Math.max(...xs)));
      const ry = Math.fround(0.5 * (Math.min(...ys) + Math.max(...ys)));
      for (let c = a; c < b; c++) {
        corners.set([xs[c - a] - rx, ys[c - a] - ry, data[c], users.get(edgeKey(c, f)) - f - 2],
                    4 * c);
        pos.set([xs[c - a], ys[c - a]], 2 * c);
        ref.set([rx, ry], 2 * c);
        face.set([a, b - a], 2 * c);
      }
      faceData.set([a, b - a, rx, ry], 4 * f);
      triangulate(xs, ys, tris, a);
    }
    const rows = n + over.length;
    const nodeData = new Float32Array(12 * rows);
    for (let v = 0; v < rows; v++) {
      const [cs, gs, i] = v < n ? [colors, gradients, v] : [mesh.overrideColors, mesh.overrideGradients, v - n];
      for (let ch = 0; ch < k; ch++) {
        nodeData[12 * v + ch] = cs[i * k + ch];
        nodeData[12 * v + 4 + ch] = gs[(i * k + ch) * 2];
        nodeData[12 * v + 8 + ch] = gs[(i * k + ch) * 2 + 1];
      }
    }
    this.cornerTex = dataTexture(gl, corners, nc);
    this.faceTex = dataTexture(gl, faceData, F);
    this.nodeTex = dataTexture(gl, nodeData, 3 * rows);

    let maxn = 3;
    for (let f = 0; f < F; f++) maxn = Math.max(maxn, off[f + 1] - off[f]);
    this.faceProg = compile(gl, FACE_VS, faceShader(KINDS[mesh.interpolant], 4 * Math.ceil(maxn / 4)));
    this.faceVao = gl.createVertexArray();
    gl.bindVertexArray(this.faceVao);
    const attr = (prog, name, data, size, integer) => {
      const loc = gl.getAttribLocation(prog, name);
      gl.bindBuffer(gl.ARRAY_BUFFER, gl.createBuffer());
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(loc);
      if (integer) gl.vertexAttribIPointer(loc, size, gl.INT, 0, 0);
      else gl.vertexAttribPointer(loc, size, gl.FLOAT, false, 0, 0);
    };
    attr(this.faceProg, "aPos", pos, 2, false);
    attr(this.faceProg, "aRef", ref, 2, false);
    attr(this.faceProg, "aFace", face, 2, true);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(tris), gl.STATIC_DRAW);
    this.triCount = tris.length;

    // Wireframe: each face's edges as lines (shared edges drawn twice, the
    // same pixels), then the nodes as points.
    const lines = new Uint32Array(2 * nc);
    for (let f = 0; f < F; f++) {
      for (let c = off[f]; c < off[f + 1]; c++) {
        lines[2 * c] = c;
        lines[2 * c + 1] = c + 1 < off[f + 1] ? c + 1 : off[f];
      }
    }
    this.wireProg = compile(gl, WIRE_VS, WIRE_FS);
    this.wireVao = gl.createVertexArray();
    gl.bindVertexArray(this.wireVao);
    attr(this.wireProg, "aPos", pos, 2, false);
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, lines, gl.STATIC_DRAW);
    this.lineCount = lines.length;
    this.nodeVao = gl.createVertexArray();
    gl.bindVertexArray(this.nodeVao);
    attr(this.wireProg, "aPos", new Float32Array(P), 2, false);
    this.nodeCount = n;
    gl.bindVertexArray(null);
  }

  /** The view that fits the whole image in the canvas. */
  homeView() {
    const { width: W, height: H } = this.mesh;
    return { zoom: Math.min(this.canvas.width / W, this.canvas.height / H), cx: W / 2, cy: H / 2 };
  }

  setView(view) {
    this.view = { ...this.view, ...view };
    this.requestDraw();
  }

  setWireframe(on) {
    this.wireframe = on;
    this.requestDraw();
  }

  /** The image point under canvas position (px, py), in device pixels from the top left. */
  imagePoint(px, py) {
    const { zoom, cx, cy } = this.view;
    return [cx + (px - this.canvas.width / 2) / zoom, cy + (py - this.canvas.height / 2) / zoom];
  }

  /** Zoom by factor about canvas position (px, py) (device pixels): that point stays put. */
  zoomAbout(factor, px, py) {
    const [x, y] = this.imagePoint(px, py);
    const zoom = Math.min(1e4, Math.max(1e-3, this.view.zoom * factor));
    this.setView({ zoom, cx: x - (px - this.canvas.width / 2) / zoom,
                   cy: y - (py - this.canvas.height / 2) / zoom });
  }

  requestDraw() {
    if (this._pending) return;
    this._pending = true;
    requestAnimationFrame(() => {
      this._pending = false;
      this.draw();
      if (this.onDraw) this.onDraw();
    });
  }

  _uniforms(prog) {
    const { gl, canvas, view } = this;
    const u = (name) => gl.getUniformLocation(prog, name);
    const hx = Math.fround(view.cx), hy = Math.fround(view.cy);
    gl.uniform2f(u("uCenter"), hx, hy);
    gl.uniform2f(u("uCenterLo"), view.cx - hx, view.cy - hy);
    gl.uniform2f(u("uHalf"), canvas.width / 2, canvas.height / 2);
    gl.uniform1f(u("uZoom"), view.zoom);
    gl.uniform2f(u("uScale"), 2 * view.zoom / canvas.width, -2 * view.zoom / canvas.height);
  }

  _drawFaces(raw) {
    const { gl } = this;
    gl.viewport(0, 0, this.canvas.width, this.canvas.height);
    gl.clearColor(0.5, 0.5, 0.5, 1);
    gl.clear(gl.COLOR_BUFFER_BIT);
    gl.useProgram(this.faceProg);
    this._uniforms(this.faceProg);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D, this.cornerTex);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, this.nodeTex);
    gl.activeTexture(gl.TEXTURE2);
    gl.bindTexture(gl.TEXTURE_2D, this.faceTex);
    const u = (name) => gl.getUniformLocation(this.faceProg, name);
    gl.uniform1i(u("uCorners"), 0);
    gl.uniform1i(u("uNodes"), 1);
    gl.uniform1i(u("uFaces"), 2);
    gl.uniform1i(u("uChannels"), this.mesh.channels.length);
    gl.uniform1i(u("uRaw"), raw ? 1 : 0);
    gl.bindVertexArray(this.faceVao);
    gl.drawElements(gl.TRIANGLES, this.triCount, gl.UNSIGNED_INT, 0);
  }

  /** Draw now (normally called through requestDraw). */
  draw() {
    const { gl } = this;
    this.frames++;
    this._drawFaces(false);
    if (this.wireframe) {
      gl.useProgram(this.wireProg);
      this._uniforms(this.wireProg);
      const gray = this.mesh.channels.length <= 2;
      gl.uniform4f(gl.getUniformLocation(this.wireProg, "uColor"), 1, gray ? 1 : 0, 1, 1);
      gl.uniform1f(gl.getUniformLocation(this.wireProg, "uPointSize"),
                   Math.max(3, Math.round(3 * (globalThis.devicePixelRatio || 1))));
      gl.bindVertexArray(this.wireVao);
      gl.drawElements(gl.LINES, this.lineCount, gl.UNSIGNED_INT, 0);
      gl.bindVertexArray(this.nodeVao);
      gl.drawArrays(gl.POINTS, 0, this.nodeCount);
    }
    gl.bindVertexArray(null);
  }

  /** The interpolant itself (unclipped float32, k channels) at every canvas pixel, rows top first. */
  readFloat() {
    const { gl, canvas } = this;
    if (!gl.getExtension("EXT_color_buffer_float")) {
      throw new ViewerError("float render targets are not supported here");
    }
    const w = canvas.width, h = canvas.height;
    const tex = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32F, w, h);
    const fb = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, tex, 0);
    this._drawFaces(true);
    const px = new Float32Array(4 * w * h);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.FLOAT, px);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.deleteFramebuffer(fb);
    gl.deleteTexture(tex);
    const k = this.mesh.channels.length;
    const out = new Float32Array(k * w * h);
    for (let j = 0; j < h; j++) {
      for (let i = 0; i < w; i++) {
        for (let c = 0; c < k; c++) out[(j * w + i) * k + c] = px[((h - 1 - j) * w + i) * 4 + c];
      }
    }
    return out;
  }
}

// ---------------------------------------------------------------------------
// The full-window page: overlay, interaction, view in the URL fragment.

function parseFragment(hash) {
  const out = {};
  for (const part of hash.replace(/^#/, "").split("&")) {
    const [key, value] = part.split("=");
    if (["zoom", "cx", "cy"].includes(key) && Number.isFinite(parseFloat(value))) {
      out[key] = parseFloat(value);
    } else if (key === "ui") {
      out.ui = value !== "0";
    } else if (key === "wire") {
      out.wire = value === "1";
    }
  }
  if (out.zoom !== undefined && !(out.zoom > 0)) delete out.zoom;
  return out;
}

function showMessage(el, text) {
  el.textContent = text;
  el.hidden = false;
}

/**
 * Run the full-window viewer in this page.
 *
 * `root` holds a canvas, a `.gm-overlay` and a `.gm-message` element (as the
 * exported HTML does); `source` is what loadMesh takes.  Resolves with
 * { viewer, firstFrameMs } once the first frame is drawn, or { error } after
 * showing the problem in the page.
 */
export async function mountPage(root, source) {
  const canvas = root.querySelector("canvas");
  const overlay = root.querySelector(".gm-overlay");
  const message = root.querySelector(".gm-message");
  let mesh, viewer;
  try {
    mesh = await loadMesh(source);
  } catch (e) {
    showMessage(message, `Cannot show this mesh: ${e.message}`);
    return { error: e.message };
  }
  const dpr = () => globalThis.devicePixelRatio || 1;
  const fit = () => {
    canvas.width = Math.max(1, Math.round(canvas.clientWidth * dpr()));
    canvas.height = Math.max(1, Math.round(canvas.clientHeight * dpr()));
  };
  fit();
  let state = parseFragment(location.hash);
  try {
    viewer = new MeshViewer(canvas, mesh, { wireframe: !!state.wire });
  } catch (e) {
    showMessage(message, e instanceof ViewerError ? e.message : `Cannot draw this mesh: ${e.message}`);
    return { error: e.message };
  }
  const fmt = (x) => String(+x.toPrecision(9));
  let written = "";
  const label = overlay.querySelector(".gm-info");
  const update = () => {
    const { zoom, cx, cy } = viewer.view;
    label.textContent = `${mesh.width} x ${mesh.height} px, ${mesh.positions.length / 2} nodes, ` +
      `${mesh.faceOffsets.length - 1} faces, ${mesh.interpolant}, zoom ${fmt(zoom / dpr())}`;
    overlay.hidden = state.ui === false;
    const params = [`zoom=${fmt(zoom)}`, `cx=${fmt(cx)}`, `cy=${fmt(cy)}`];
    if (state.ui === false) params.push("ui=0");
    if (viewer.wireframe) params.push("wire=1");
    written = "#" + params.join("&");
    if (location.hash !== written) history.replaceState(null, "", written);
  };
  const fromFragment = () => {
    state = parseFragment(location.hash);
    const home = viewer.homeView();
    viewer.wireframe = !!state.wire;
    viewer.setView({ zoom: state.zoom ?? home.zoom, cx: state.cx ?? home.cx, cy: state.cy ?? home.cy });
  };
  fromFragment();
  viewer.onDraw = update;
  addEventListener("hashchange", () => { if (location.hash !== written) fromFragment(); });
  addEventListener("resize", () => { fit(); viewer.requestDraw(); });

  const toggle = () => viewer.setWireframe(!viewer.wireframe);
  overlay.querySelector(".gm-wire").addEventListener("click", toggle);
  addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key === "w" || e.key === "W") toggle();
    else if (e.key === "0") viewer.setView(viewer.homeView());
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const unit = e.deltaMode === 1 ? 16 : e.deltaMode === 2 ? 400 : 1;
    viewer.zoomAbout(Math.exp(-0.002 * e.deltaY * unit), e.offsetX * dpr(), e.offsetY * dpr());
  }, { passive: false });
  // Drag pans; two pointers pinch-zoom about their midpoint.
  const pointers = new Map();
  const pinch = () => {
    const [a, b] = [...pointers.values()];
    return { d: Math.hypot(a.x - b.x, a.y - b.y), x: (a.x + b.x) / 2, y: (a.y + b.y) / 2 };
  };
  let last = null;
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.offsetX * dpr(), y: e.offsetY * dpr() });
    last = pointers.size === 2 ? pinch() : null;
  });
  canvas.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p) return;
    const x = e.offsetX * dpr(), y = e.offsetY * dpr();
    if (pointers.size === 1) {
      const { zoom, cx, cy } = viewer.view;
      viewer.setView({ cx: cx - (x - p.x) / zoom, cy: cy - (y - p.y) / zoom });
    }
    p.x = x;
    p.y = y;
    if (pointers.size === 2) {
      const now = pinch();
      if (last && last.d > 0) {
        const { zoom, cx, cy } = viewer.view;
        viewer.setView({ cx: cx - (now.x - last.x) / zoom, cy: cy - (now.y - last.y) / zoom });
        viewer.zoomAbout(now.d / last.d, now.x, now.y);
      }
      last = now;
    }
  });
  const release = (e) => {
    pointers.delete(e.pointerId);
    last = null;
  };
  canvas.addEventListener("pointerup", release);
  canvas.addEventListener("pointercancel", release);
  canvas.style.touchAction = "none";

  // The first frame, drawn and finished (a one-pixel read waits for the GPU).
  await new Promise((resolve) => {
    viewer.onDraw = () => {
      update();
      viewer.gl.readPixels(0, 0, 1, 1, viewer.gl.RGBA, viewer.gl.UNSIGNED_BYTE, new Uint8Array(4));
      viewer.onDraw = update;
      resolve();
    };
    viewer.requestDraw();
  });
  return { viewer, firstFrameMs: performance.now() };
}
