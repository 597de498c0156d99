// Readers of gradmesh mesh files: the compact binary .gmz (versions 1 and 2) and the
// JSON format (versions 1 and 2), both specified in docs/mesh-format.md.  Everything
// that knows the file layout lives here, so a new .gmz version changes only
// this module.
//
// decodeMesh(bytes) -> {
//   width, height, channels: [string], interpolant: "cmv" | "mv" | "wachspress",
//   positions: Float64Array(2N)  (x, y per node),
//   colors: Float64Array(N k), gradients: Float64Array(N k 2)  (d/dx, d/dy per channel),
//   faceOffsets: Int32Array(F + 1), faceNodes: Int32Array(corners),
//   tears: Int32Array(2T)  (node pairs of the torn edges),
//   overrideCorners: Int32Array(M)  (the flat corner index of each corner override),
//   overrideColors: Float64Array(M k), overrideGradients: Float64Array(M k 2)
// }
// A face corner with an override sees its data instead of its node's.
// Values are the same float64 numbers gradmesh.formats.gmz.decode produces.  Errors
// are thrown as MeshError with a one-line message.  The structure is checked
// (counts, indices, finite numbers, nodes inside the image); the geometric
// rules (simple faces that tile the image) are the writer's job.

import { decompress } from "./vendor/fzstd.js";

export const GMZ_MAGIC = [0x89, 0x47, 0x4d, 0x5a, 0x0d, 0x0a, 0x1a, 0x0a];
export const GMZ_VERSIONS = [1, 2];
export const INTERPOLANTS = ["cmv", "mv", "wachspress"];
const MAX_RAW = 2 ** 31;
const MAX_LATTICE = 2 ** 20;
const MAX_CODE = 2 ** 40;
const MAX_SHIFT = 60;
const NO_REFERENCE = 255;
const SEC_END = 0;
const SEC_OPTIONAL = 0x80;
const SECTIONS = [1, 2, 3]; // faces, positions, values
const SEC_TEARS = 4;        // torn edges and corner overrides, when the mesh has them

export class MeshError extends Error {
  constructor(message) {
    super(message);
    this.name = "MeshError";
  }
}

let crcTable = null;

function crc32(bytes, end) {
  if (!crcTable) {
    crcTable = new Uint32Array(256);
    for (let n = 0; n < 256; n++) {
      let c = n;
      for (let k = 0; k < 8; k++) c = c & 1 ? 0xedb88320 ^ (c >>> 1) : c >>> 1;
      crcTable[n] = c >>> 0;
    }
  }
  let c = 0xffffffff;
  for (let i = 0; i < end; i++) c = crcTable[(c ^ bytes[i]) & 0xff] ^ (c >>> 8);
  return (c ^ 0xffffffff) >>> 0;
}

// Cursor over the decompressed payload; every overrun is a clear error.
class Reader {
  constructor(bytes) {
    this.bytes = bytes;
    this.view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
    this.pos = 0;
  }

  take(n) {
    if (n < 0 || this.pos + n > this.bytes.length) {
      throw new MeshError("corrupt payload: it ends early");
    }
    const at = this.pos;
    this.pos += n;
    return at;
  }

  u8() { return this.view.getUint8(this.take(1)); }
  u32() { return this.view.getUint32(this.take(4), true); }
  f64() { return this.view.getFloat64(this.take(8), true); }

  // A stream: u8 byte width, u32 count, the bytes plane by plane (all lowest
  // bytes first).  Returns the words as 8-byte little-endian rows.
  words(count, what) {
    const width = this.u8();
    const n = this.u32();
    if (![1, 2, 4, 8].includes(width) || n !== count) {
      throw new MeshError(`corrupt payload: ${what} stream has ${n} values of ${width} bytes, ` +
                          `expected ${count}`);
    }
    const at = this.take(width * n);
    const full = new Uint8Array(8 * n);
    for (let b = 0; b < width; b++) {
      const plane = at + b * n;
      for (let i = 0; i < n; i++) full[8 * i + b] = this.bytes[plane + i];
    }
    return full;
  }

  // Unsigned words as exact Numbers (they must stay below 2^53).
  unsigned(count, what) {
    const full = this.words(count, what);
    const v = new DataView(full.buffer);
    const out = new Float64Array(count);
    for (let i = 0; i < count; i++) {
      const hi = v.getUint32(8 * i + 4, true);
      if (hi >= 2 ** 21) throw new MeshError(`corrupt payload: ${what} value beyond 2^53`);
      out[i] = hi * 2 ** 32 + v.getUint32(8 * i, true);
    }
    return out;
  }

  // Zig-zag coded signed integers (0, -1, 1, -2, ... stored as 0, 1, 2, 3, ...).
  signed(count, what) {
    const u = this.unsigned(count, what);
    for (let i = 0; i < count; i++) u[i] = u[i] % 2 === 0 ? u[i] / 2 : -(u[i] + 1) / 2;
    return u;
  }

  floats(count, what) {
    return new Float64Array(this.words(count, what).buffer);
  }

  done(what) {
    if (this.pos !== this.bytes.length) throw new MeshError(`corrupt payload: unexpected bytes after ${what}`);
  }

  // A sub-reader over the next n bytes (a section's body).
  sub(n) {
    const at = this.take(n);
    return new Reader(this.bytes.subarray(at, at + n));
  }
}

// 2^-s for an integer 0 <= s, exactly (repeated halving; no Math.pow).
function pow2neg(s) {
  let v = 1;
  for (let i = 0; i < s; i++) v *= 0.5;
  return v;
}

// 2^e for an integer |e| <= 1000 as a double, exactly (subnormals included).
function pow2(e) {
  let v = 1;
  if (e >= 0) for (let i = 0; i < e; i++) v *= 2;
  else for (let i = 0; i < -e; i++) v *= 0.5;
  return v;
}

function cumsum(a) {
  let s = 0;
  for (let i = 0; i < a.length; i++) {
    s += a[i];
    a[i] = s;
  }
  return a;
}

// size * u exactly rounded once, as numpy's int64 product converted to float64.
function exactProduct(size, u) {
  const p = size * u;
  return Number.isSafeInteger(p) ? p : Number(BigInt(size) * BigInt(u));
}

function decodePositionsV1(r, width, height, n) {
  const mode = r.u8();
  const out = new Float64Array(2 * n);
  if (mode === 1) return r.floats(2 * n, "position");
  if (mode !== 0) throw new MeshError(`corrupt payload: position mode ${mode}`);
  [[width, "x"], [height, "y"]].forEach(([size, what], axis) => {
    const div = r.u32();
    const f = r.u8();
    if (!(div >= 1 && div <= MAX_LATTICE && f <= 40)) {
      throw new MeshError(`corrupt payload: ${what} lattice ${div} x 2^${f}`);
    }
    const steps = cumsum(r.signed(n, `${what} lattice`));
    const frac = r.unsigned(n, `${what} fraction`);
    const denom = div * 2 ** f;
    for (let i = 0; i < n; i++) {
      out[2 * i + axis] = exactProduct(size, steps[i] * 2 ** f + frac[i]) / denom;
    }
  });
  return out;
}

function decodeValuesV1(r, n, k) {
  const mode = r.u8();
  if (mode === 1) return [r.floats(n * k, "colour"), r.floats(n * k * 2, "gradient")];
  if (mode !== 0) throw new MeshError(`corrupt payload: value mode ${mode}`);
  const step = r.f64();
  const lo = [];
  for (let c = 0; c < k; c++) lo.push(r.f64());
  const codes = r.signed(n * k, "colour");
  const colors = new Float64Array(n * k);
  const sums = new Float64Array(k);
  for (let i = 0; i < n; i++) {
    for (let c = 0; c < k; c++) {
      sums[c] += codes[i * k + c];
      colors[i * k + c] = lo[c] + sums[c] * step;
    }
  }
  const expo = cumsum(r.signed(n, "gradient step"));
  for (let i = 0; i < n; i++) {
    if (expo[i] < -1000 || expo[i] > 1000) {
      throw new MeshError("corrupt payload: gradient step out of range");
    }
  }
  const gradients = r.signed(n * k * 2, "gradient");
  for (let i = 0; i < n; i++) {
    const s = 2 ** expo[i];
    for (let j = 0; j < 2 * k; j++) gradients[i * 2 * k + j] *= s;
  }
  return [colors, gradients];
}

function decodePositions(r, width, height, n) {
  const mode = r.u8();
  if (mode === 1) return r.floats(2 * n, "position");
  if (mode !== 0) throw new MeshError(`corrupt payload: position mode ${mode}`);
  const bits = r.u8();
  const out = new Float64Array(2 * n);
  [[width, "x"], [height, "y"]].forEach(([size, what], axis) => {
    const div = r.u32();
    if (!(div >= 1 && div <= MAX_LATTICE)) {
      throw new MeshError(`corrupt payload: ${what} lattice of ${div} divisions`);
    }
    const j = cumsum(r.signed(n, `${what} lattice`));
    const extra = r.unsigned(n, `${what} extra bits`);
    const o = r.signed(n, `${what} offset`);
    for (let i = 0; i < n; i++) {
      if (bits + extra[i] > MAX_SHIFT || Math.abs(j[i]) > MAX_CODE || Math.abs(o[i]) > MAX_CODE) {
        throw new MeshError(`corrupt payload: ${what} position codes out of range`);
      }
      out[2 * i + axis] = (size * j[i]) / div + o[i] * pow2neg(bits + extra[i]);
    }
  });
  return out;
}

// Channel references: u8 per channel, 255 or a channel whose own is 255.
function references(r, k, what) {
  const refs = [];
  for (let c = 0; c < k; c++) refs.push(r.u8());
  refs.forEach((ref, c) => {
    if (ref !== NO_REFERENCE && (ref >= k || refs[ref] !== NO_REFERENCE)) {
      throw new MeshError(`corrupt payload: ${what} channel ${c} has reference ${ref}`);
    }
  });
  return refs;
}

// A stream stored channel by channel (`per` values per node and channel),
// references added back; returned node-major: out[(i * k + c) * per + a].
function channelStream(r, n, k, per, what) {
  const refs = references(r, k, what);
  const v = r.signed(n * k * per, what);
  const out = new Float64Array(n * k * per);
  for (let c = 0; c < k; c++) {
    for (let a = 0; a < per; a++) {
      for (let i = 0; i < n; i++) out[(i * k + c) * per + a] = v[(c * per + a) * n + i];
    }
  }
  refs.forEach((ref, c) => {
    if (ref === NO_REFERENCE) return;
    for (let i = 0; i < n; i++) {
      for (let a = 0; a < per; a++) out[(i * k + c) * per + a] += out[(i * k + ref) * per + a];
    }
  });
  for (let i = 0; i < out.length; i++) {
    if (Math.abs(out[i]) > MAX_CODE) throw new MeshError("corrupt payload: value codes out of range");
  }
  return out;
}

// Parents of node i: the nodes j < i sharing a face edge with it, increasing (CSR).
function parentsOf(faceOffsets, faceNodes, n) {
  const pairs = [];
  for (let f = 0; f + 1 < faceOffsets.length; f++) {
    const lo = faceOffsets[f];
    const len = faceOffsets[f + 1] - lo;
    for (let t = 0; t < len; t++) {
      const a = faceNodes[lo + t];
      const b = faceNodes[lo + (t + 1) % len];
      pairs.push(Math.max(a, b) * n + Math.min(a, b));
    }
  }
  pairs.sort((x, y) => x - y);
  const start = new Int32Array(n + 1);
  const parents = [];
  let last = -1;
  for (const key of pairs) {
    if (key === last) continue;
    last = key;
    const child = Math.floor(key / n);
    parents.push(key - child * n);
    start[child + 1]++;
  }
  for (let i = 0; i < n; i++) start[i + 1] += start[i];
  return [start, Int32Array.from(parents)];
}

// [colours, gradients, codes]: codes {s, t, expo, gcodes, ccodes} of a quantised
// block (for the corner overrides), null for an exact one.
function decodeValues(r, n, k, faceOffsets, faceNodes, positions) {
  const mode = r.u8();
  if (mode === 1) return [r.floats(n * k, "colour"), r.floats(n * k * 2, "gradient"), null];
  if (mode !== 0) throw new MeshError(`corrupt payload: value mode ${mode}`);
  const s = r.f64();
  const t = r.f64();
  if (!(Number.isFinite(s) && s > 0 && Number.isFinite(t) && t > 0)) {
    throw new MeshError("corrupt payload: value steps");
  }
  const expo = cumsum(r.signed(n, "gradient step"));
  for (let i = 0; i < n; i++) {
    if (Math.abs(expo[i]) > 1000) throw new MeshError("corrupt payload: gradient step out of range");
  }
  const gradients = channelStream(r, n, k, 2, "gradient");
  const gcodes = gradients.slice();
  for (let i = 0; i < n; i++) {
    const step = t * pow2(expo[i]);
    for (let j = 0; j < 2 * k; j++) gradients[i * 2 * k + j] *= step;
  }
  const codes = channelStream(r, n, k, 1, "colour");   // residuals, then codes in place
  const [start, parents] = parentsOf(faceOffsets, faceNodes, n);
  for (let i = 0; i < n; i++) {
    const lo = start[i];
    const m = start[i + 1] - lo;
    for (let c = 0; c < k; c++) {
      if (m === 0) continue;
      let acc = 0.0;
      const gx = gradients[(i * k + c) * 2];
      const gy = gradients[(i * k + c) * 2 + 1];
      for (let q = lo; q < lo + m; q++) {
        const j = parents[q];
        acc += codes[j * k + c] * s
          + 0.125 * ((gradients[(j * k + c) * 2] + gx) * (positions[2 * i] - positions[2 * j])
                     + (gradients[(j * k + c) * 2 + 1] + gy) * (positions[2 * i + 1] - positions[2 * j + 1]));
      }
      codes[i * k + c] += Math.floor(acc / m / s + 0.5);
    }
  }
  const ccodes = codes.slice();
  for (let i = 0; i < n * k; i++) codes[i] *= s;
  return [codes, gradients, { s, t, expo, gcodes, ccodes }];
}

// Section 4: torn edges, the overrides' corners and their values (an override's
// codes are its node's plus the stored difference).
function decodeTears(r, k, faceOffsets, faceNodes, quant) {
  const T = r.u32();
  const M = r.u32();
  const F = faceOffsets.length - 1;
  if (Math.max(T, M) > faceOffsets[F]) {
    throw new MeshError("corrupt payload: more tears or corner overrides than corners");
  }
  const a = cumsum(r.signed(T, "tear node"));
  const span = r.signed(T, "tear span");
  const tears = new Int32Array(2 * T);
  for (let i = 0; i < T; i++) {
    tears[2 * i] = a[i];
    tears[2 * i + 1] = a[i] + span[i];
  }
  const face = cumsum(r.signed(M, "override face"));
  const pos = r.unsigned(M, "override corner");
  const corner = new Int32Array(M);
  for (let m = 0; m < M; m++) {
    const f = face[m];
    if (!(f >= 0 && f < F && pos[m] < faceOffsets[f + 1] - faceOffsets[f])) {
      throw new MeshError("corrupt payload: a corner override names no corner of a face");
    }
    corner[m] = faceOffsets[f] + pos[m];
  }
  if (!quant) {
    return { tears, overrideCorners: corner, overrideColors: r.floats(M * k, "override colour"),
             overrideGradients: r.floats(M * k * 2, "override gradient") };
  }
  const dg = r.signed(M * k * 2, "override gradient");  // channel, axis, override
  const dc = r.signed(M * k, "override colour");        // channel, override
  // Each difference is from the previous override at the same node, the first from the node.
  const cc = new Float64Array(M * k);
  const gc = new Float64Array(M * k * 2);
  const last = new Map();
  for (let m = 0; m < M; m++) {
    const v = faceNodes[corner[m]];
    const p = last.has(v) ? last.get(v) : -1;
    last.set(v, m);
    for (let c = 0; c < k; c++) {
      cc[m * k + c] = (p < 0 ? quant.ccodes[v * k + c] : cc[p * k + c]) + dc[c * M + m];
      for (let x = 0; x < 2; x++) {
        gc[(m * k + c) * 2 + x] = (p < 0 ? quant.gcodes[(v * k + c) * 2 + x] : gc[(p * k + c) * 2 + x])
          + dg[(c * 2 + x) * M + m];
      }
    }
  }
  const colors = new Float64Array(M * k);
  const gradients = new Float64Array(M * k * 2);
  for (let m = 0; m < M; m++) {
    const v = faceNodes[corner[m]];
    const step = quant.t * pow2(quant.expo[v]);
    for (let j = 0; j < k; j++) colors[m * k + j] = cc[m * k + j] * quant.s;
    for (let j = 0; j < 2 * k; j++) gradients[m * 2 * k + j] = gc[m * 2 * k + j] * step;
  }
  return { tears, overrideCorners: corner, overrideColors: colors, overrideGradients: gradients };
}

const UNTORN = { tears: new Int32Array(0), overrideCorners: new Int32Array(0),
                 overrideColors: new Float64Array(0), overrideGradients: new Float64Array(0) };

// The sections of a version-2 payload up to the end tag: {tag: Reader}.
function sections(r) {
  const out = {};
  let last = 0;
  for (let tag = r.u8(); tag !== SEC_END; tag = r.u8()) {
    const body = r.sub(r.u32());
    if (tag & SEC_OPTIONAL) continue;
    if (!SECTIONS.includes(tag) && tag !== SEC_TEARS) throw new MeshError(`corrupt payload: unknown section ${tag} (a newer writer's?)`);
    if (tag <= last) throw new MeshError(`corrupt payload: section ${tag} out of order or repeated`);
    out[tag] = body;
    last = tag;
  }
  for (const tag of SECTIONS) {
    if (!out[tag]) throw new MeshError(`corrupt payload: section ${tag} is missing`);
  }
  return out;
}

/** Decode .gmz bytes (Uint8Array or ArrayBuffer) into a mesh (see the top of this file). */
export function decodeGmz(data) {
  const bytes = data instanceof Uint8Array ? data : new Uint8Array(data);
  if (bytes.length < 24) {
    throw new MeshError(`truncated: ${bytes.length} bytes, a .gmz file has at least 24`);
  }
  const head = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  if (!GMZ_MAGIC.every((b, i) => bytes[i] === b)) {
    throw new MeshError("not a .gmz file (wrong magic bytes)");
  }
  const version = head.getUint16(8, true);
  if (!GMZ_VERSIONS.includes(version)) {
    throw new MeshError(`unsupported .gmz version ${version}; this reader knows versions ` +
                        `${GMZ_VERSIONS.join(", ")}`);
  }
  const flags = head.getUint16(10, true);
  const rawSize = head.getUint32(12, true);
  const compSize = head.getUint32(16, true);
  const expected = 24 + compSize;
  if (bytes.length !== expected) {
    const what = bytes.length < expected ? "truncated" : "trailing bytes";
    throw new MeshError(`${what}: the header gives ${expected} bytes, the file has ` +
                        `${bytes.length}`);
  }
  if (crc32(bytes, expected - 4) !== head.getUint32(expected - 4, true)) {
    throw new MeshError("checksum mismatch: the file is corrupted");
  }
  if (flags !== 0 || rawSize > MAX_RAW) throw new MeshError("corrupt header");
  let raw;
  try {
    raw = decompress(bytes.subarray(20, expected - 4));
  } catch (e) {
    throw new MeshError(`corrupt compressed data: ${e.message}`);
  }
  if (raw.length !== rawSize) {
    throw new MeshError("corrupt compressed data: wrong decompressed size");
  }
  return decodePayload(new Reader(raw), version);
}

function decodePayload(r, version) {
  const width = r.u32();
  const height = r.u32();
  const n = r.u32();
  const nFaces = r.u32();
  const k = r.u8();
  const interp = r.u8();
  if (interp >= INTERPOLANTS.length) throw new MeshError(`corrupt payload: interpolant code ${interp}`);
  const channels = [];
  const utf8 = new TextDecoder("utf-8", { fatal: true });
  for (let c = 0; c < k; c++) {
    const len = r.u8();
    const at = r.take(len);
    try {
      channels.push(utf8.decode(r.bytes.subarray(at, at + len)));
    } catch (e) {
      throw new MeshError("corrupt payload: a channel name is not UTF-8");
    }
  }
  const bodies = version === 1 ? null : sections(r);
  const fr = version === 1 ? r : bodies[1];
  const lengths = fr.unsigned(nFaces, "face length");
  const faceOffsets = new Int32Array(nFaces + 1);
  for (let f = 0; f < nFaces; f++) {
    if (lengths[f] < 3) throw new MeshError(`face ${f}: has ${lengths[f]} nodes, needs at least 3`);
    if (faceOffsets[f] + lengths[f] > 2 ** 31 - 1) throw new MeshError("corrupt payload: too many corners");
    faceOffsets[f + 1] = faceOffsets[f] + lengths[f];
  }
  const corners = faceOffsets[nFaces];
  const deltas = fr.signed(corners, "face node");
  // Each loop's first node is a delta from the previous loop's first node,
  // every other node a delta from its predecessor in the loop.
  const faceNodes = new Int32Array(corners);
  let first = 0;
  for (let f = 0; f < nFaces; f++) {
    let node = first + deltas[faceOffsets[f]];
    first = node;
    for (let c = faceOffsets[f]; c < faceOffsets[f + 1]; c++) {
      if (c > faceOffsets[f]) node += deltas[c];
      if (!(node >= 0 && node < n)) {
        throw new MeshError(`face ${f}: node index ${node} is not in [0, ${n})`);
      }
      faceNodes[c] = node;
    }
  }
  let positions, colors, gradients, quant;
  let torn = UNTORN;
  if (version === 1) {
    positions = decodePositionsV1(r, width, height, n);
    [colors, gradients] = decodeValuesV1(r, n, k);
  } else {
    positions = decodePositions(bodies[2], width, height, n);
    [colors, gradients, quant] = decodeValues(bodies[3], n, k, faceOffsets, faceNodes, positions);
    if (bodies[SEC_TEARS]) torn = decodeTears(bodies[SEC_TEARS], k, faceOffsets, faceNodes, quant);
    for (const tag of Object.keys(bodies)) bodies[tag].done(`section ${tag}`);
  }
  r.done("the mesh");
  return checkMesh({ width, height, channels, interpolant: INTERPOLANTS[interp], positions,
                     colors, gradients, faceOffsets, faceNodes, ...torn });
}

function flatNumbers(rows, inner, name) {
  if (!Array.isArray(rows)) throw new MeshError(`${name} must be an array`);
  const width = inner.reduce((a, b) => a * b, 1);
  const out = new Float64Array(rows.length * width);
  const walk = (v, depth, at) => {
    if (depth === inner.length) {
      if (typeof v !== "number") throw new MeshError(`${name}: ${JSON.stringify(v)} is not a number`);
      out[at] = v;
      return;
    }
    if (!Array.isArray(v) || v.length !== inner[depth]) {
      throw new MeshError(`${name}: expected rows of shape (${inner.join(", ")})`);
    }
    const stride = inner.slice(depth + 1).reduce((a, b) => a * b, 1);
    v.forEach((x, i) => walk(x, depth + 1, at + i * stride));
  };
  rows.forEach((row, i) => walk(row, 0, i * width));
  return out;
}

/** Parse the JSON mesh format (a string) into a mesh (see the top of this file). */
export function parseJsonMesh(text) {
  let doc;
  try {
    doc = JSON.parse(text);
  } catch (e) {
    throw new MeshError(`not a mesh file: ${e.message}`);
  }
  if (doc === null || typeof doc !== "object" || doc.format !== "gradmesh") {
    throw new MeshError('not a gradmesh JSON file ("format" is not "gradmesh")');
  }
  if (doc.version !== 1 && doc.version !== 2) {
    throw new MeshError(`unsupported mesh version ${JSON.stringify(doc.version)}`);
  }
  const { width, height, channels, interpolant } = doc;
  if (!Number.isInteger(width) || !Number.isInteger(height) || width < 1 || height < 1) {
    throw new MeshError("width and height must be positive integers");
  }
  if (!Array.isArray(channels) || !channels.every((c) => typeof c === "string")) {
    throw new MeshError("channels must be an array of strings");
  }
  if (!INTERPOLANTS.includes(interpolant)) {
    throw new MeshError(`unknown interpolant ${JSON.stringify(interpolant)}`);
  }
  const k = channels.length;
  const positions = flatNumbers(doc.positions, [2], "positions");
  const n = positions.length / 2;
  const colors = flatNumbers(doc.colors, [k], "colors");
  const gradients = flatNumbers(doc.gradients, [k, 2], "gradients");
  if (colors.length !== n * k || gradients.length !== n * k * 2) {
    throw new MeshError("positions, colors and gradients must have one row per node");
  }
  if (!Array.isArray(doc.faces)) throw new MeshError("faces must be an array");
  const faceOffsets = new Int32Array(doc.faces.length + 1);
  doc.faces.forEach((f, i) => {
    if (!Array.isArray(f) || f.length < 3) throw new MeshError(`face ${i}: needs at least 3 nodes`);
    faceOffsets[i + 1] = faceOffsets[i] + f.length;
  });
  const faceNodes = new Int32Array(faceOffsets[doc.faces.length]);
  doc.faces.forEach((f, i) => f.forEach((v, j) => {
    if (!Number.isInteger(v) || v < 0 || v >= n) {
      throw new MeshError(`face ${i}: node index ${JSON.stringify(v)} is not in [0, ${n})`);
    }
    faceNodes[faceOffsets[i] + j] = v;
  }));
  const torn = doc.version === 2 ? jsonTears(doc, k, faceOffsets, faceNodes) : UNTORN;
  return checkMesh({ width, height, channels, interpolant, positions, colors, gradients,
                     faceOffsets, faceNodes, ...torn });
}

// Version 2's torn edges and corner overrides, the overrides by flat corner index.
function jsonTears(doc, k, faceOffsets, faceNodes) {
  const tears = Int32Array.from(flatNumbers(doc.tears, [2], "tears"));
  const pairs = flatNumbers(doc.corners, [2], "corners");
  const M = pairs.length / 2;
  const overrideCorners = new Int32Array(M);
  for (let m = 0; m < M; m++) {
    const f = pairs[2 * m];
    const v = pairs[2 * m + 1];
    let at = -1;
    if (Number.isInteger(f) && f >= 0 && f + 1 < faceOffsets.length) {
      for (let c = faceOffsets[f]; c < faceOffsets[f + 1]; c++) if (faceNodes[c] === v) at = c;
    }
    if (at < 0) throw new MeshError(`corner override ${m}: node ${v} is not a corner of face ${f}`);
    overrideCorners[m] = at;
  }
  const overrideColors = flatNumbers(doc.corner_colors, [k], "corner_colors");
  const overrideGradients = flatNumbers(doc.corner_gradients, [k, 2], "corner_gradients");
  if (overrideColors.length !== M * k || overrideGradients.length !== M * k * 2) {
    throw new MeshError("corners, corner_colors and corner_gradients must have one row per override");
  }
  return { tears, overrideCorners, overrideColors, overrideGradients };
}

function checkMesh(m) {
  if (m.faceOffsets.length < 2) throw new MeshError("the mesh has no faces");
  for (const [name, a] of [["position", m.positions], ["colour", m.colors], ["gradient", m.gradients],
                           ["colour", m.overrideColors], ["gradient", m.overrideGradients]]) {
    for (let i = 0; i < a.length; i++) {
      if (!Number.isFinite(a[i])) throw new MeshError(`a ${name} is not a finite number`);
    }
  }
  for (let i = 0; i < m.positions.length; i += 2) {
    const x = m.positions[i];
    const y = m.positions[i + 1];
    if (x < 0 || x > m.width || y < 0 || y > m.height) {
      throw new MeshError(`node ${i / 2} at (${x}, ${y}) is outside the ${m.width}x${m.height} image`);
    }
  }
  return m;
}

/** Decode mesh bytes of either format: .gmz by its magic bytes, otherwise JSON text. */
export function decodeMesh(data) {
  const bytes = data instanceof Uint8Array ? data : new Uint8Array(data);
  if (bytes.length >= 8 && GMZ_MAGIC.every((b, i) => bytes[i] === b)) return decodeGmz(bytes);
  return parseJsonMesh(new TextDecoder("utf-8").decode(bytes));
}
