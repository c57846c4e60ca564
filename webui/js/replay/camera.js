// A recorded camera next to the replay: shows the image of one camera nearest in time to
// the player's current time, fetching each image once (its URL names the replay frame
// recorded nearest to the image, so the browser's cache serves repeats) and never more
// than one at a time, so fast playback skips images instead of queueing requests.
//
//   new CameraFeed(imgElement, player, 'head_cam');

import { cameraUrl } from './data.js';

function nearestIndex(times, t) {
  let lo = 0;
  let hi = times.length - 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (times[mid] <= t) lo = mid; else hi = mid;
  }
  return Math.abs(times[hi] - t) < Math.abs(times[lo] - t) ? hi : lo;
}

export class CameraFeed {
  constructor(img, player, name) {
    this.img = img;
    this.player = player;
    this.name = name;
    this.shown = -1;
    this.loading = false;
    this._update = () => this.update();
    player.addEventListener('timeupdate', this._update);
    this.update();
  }

  get camera() {
    return this.player.replay?.header.cameras.find((c) => c.name === this.name);
  }

  update() {
    const camera = this.camera;
    if (!camera || !camera.t_s.length || this.loading) return;
    const j = nearestIndex(camera.t_s, this.player.currentTime);
    if (j === this.shown || j === this.failed) return;
    const k = this.player.replay.nearestFrame(camera.t_s[j]);
    const next = new Image();
    this.loading = true;
    next.onload = () => {
      this.img.src = next.src;
      this.img.dataset.cameraFrame = String(j);
      this.shown = j;
      this.loading = false;
      this.update();
    };
    next.onerror = () => { this.loading = false; this.failed = j; };
    next.src = cameraUrl(this.player.episodeId, this.name, k);
  }

  dispose() {
    this.player.removeEventListener('timeupdate', this._update);
  }
}
