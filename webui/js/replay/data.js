// Loading replays: the workcell model (fetched once per page) and an episode's payload.
//
// The payload (GET /api/episodes/{id}/replay) is b"DFRP", a little-endian u32 header
// length, the JSON header, padding to 8 bytes, then float32 arrays whose names, shapes
// and byte offsets the header lists (backend/replay/wire.py). Each array becomes a
// Float32Array view of the response buffer: no copy, no parse.

import { ApiError } from '../api.js';

const MAGIC = 'DFRP';
const FORMAT = 'dfactory.replay/1';
let modelPromise = null;

async function failure(res) {
  const body = await res.json().catch(() => null);
  return new ApiError(res.status, body);
}

// The workcell model, fetched once per page however many players ask.
export function fetchModel() {
  if (!modelPromise) {
    modelPromise = fetch('/api/replay/model', { headers: { Accept: 'application/json' } })
      .then(async (res) => {
        if (!res.ok) throw await failure(res);
        return res.json();
      });
    modelPromise.catch(() => { modelPromise = null; });
  }
  return modelPromise;
}

// Splits a payload buffer into its header and named Float32Array views.
export function parsePayload(buffer) {
  const view = new DataView(buffer);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== MAGIC) throw new Error(`not a replay payload (magic ${JSON.stringify(magic)})`);
  const length = view.getUint32(4, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 8, length)));
  if (header.format !== FORMAT) throw new Error(`replay format ${header.format}, expected ${FORMAT}`);
  const blob = 8 + length + ((8 - ((8 + length) % 8)) % 8);
  const arrays = {};
  for (const entry of header.arrays) {
    const count = entry.shape.reduce((a, b) => a * b, 1);
    arrays[entry.name] = new Float32Array(buffer, blob + entry.offset, count);
  }
  return { header, arrays };
}

// One episode's replay, ready to play: header fields plus frame-indexed accessors.
export class Replay {
  constructor(header, arrays) {
    this.header = header;
    this.arrays = arrays;
    this.times = arrays.t_s;
    this.frameCount = header.frame_count;
    this.n = header.joint_names.length;
    this.m = header.object_names.length;
  }

  get startTime() { return this.frameCount ? this.times[0] : 0; }

  get endTime() { return this.frameCount ? this.times[this.frameCount - 1] : 0; }

  // The frame shown at time t: the last one recorded at or before t.
  frameAt(t) {
    const times = this.times;
    if (!this.frameCount || t <= times[0]) return 0;
    let lo = 0;
    let hi = this.frameCount - 1;
    if (t >= times[hi]) return hi;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (times[mid] <= t) lo = mid; else hi = mid;
    }
    return lo;
  }

  // The frame recorded nearest to t.
  nearestFrame(t) {
    const k = this.frameAt(t);
    if (k + 1 < this.frameCount && this.times[k + 1] - t < t - this.times[k]) return k + 1;
    return k;
  }

  qpos(k) { return this.arrays.qpos.subarray(k * this.n, (k + 1) * this.n); }

  objectPos(k) { return this.arrays.object_pos.subarray(k * this.m * 3, (k + 1) * this.m * 3); }

  objectQuat(k) { return this.arrays.object_quat.subarray(k * this.m * 4, (k + 1) * this.m * 4); }

  targetPos(k, arm) { return this.arrays.target_pos.subarray((k * 2 + arm) * 3, (k * 2 + arm + 1) * 3); }

  targetQuat(k, arm) { return this.arrays.target_quat.subarray((k * 2 + arm) * 4, (k * 2 + arm + 1) * 4); }

  gripper(k, arm) { return this.arrays.gripper[k * 2 + arm]; }

  clamped(k, arm) { return this.arrays.target_clamped[k * 2 + arm] > 0.5; }
}

// Fetches and parses one episode's replay; blind leaves out its tutor and outcome.
export async function fetchReplay(episodeId, { blind = false } = {}) {
  const query = blind ? '?blind=true' : '';
  const res = await fetch(`/api/episodes/${encodeURIComponent(episodeId)}/replay${query}`);
  if (!res.ok) throw await failure(res);
  const { header, arrays } = parsePayload(await res.arrayBuffer());
  return new Replay(header, arrays);
}

// URL of the recorded image of one camera nearest to replay frame k.
export function cameraUrl(episodeId, name, k) {
  return `/api/episodes/${encodeURIComponent(episodeId)}/replay/camera/${encodeURIComponent(name)}?frame=${k}`;
}
