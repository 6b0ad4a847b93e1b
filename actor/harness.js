// Installed into chrome://dino by actor/browser.py as `(harness)(options)`. It drives the
// browser's own game from outside: no game code is copied, and the game's logic runs as
// shipped. The harness replaces the page's clock, frame scheduler and random numbers,
// silences the visibility pause and the HI score, counts the game's updates, and takes
// what only serves the screen away from it (the canvas off the page, the page's CSS
// night filter): the canvas's pixels are the same.
//
// options.clock "stepped": performance.now is a virtual clock and requestAnimationFrame
//   callbacks are queued, so the game advances only when stepped, identically for the
//   same seed and actions.
// options.clock "realtime": the game runs at its own 60 fps on the real clock; only
//   Math.random is seeded.
// options.region [x, y, w, h]: the rectangle of the canvas each frame returns (w % 8 == 0).
//
// Frames are the canvas's alpha channel (the shapes are drawn in one colour on a
// transparent canvas), one bit per pixel, row-major, most significant bit first, as
//   "b" + base64(packed bytes)                                      (dense), or
//   "s" + base64(uint16 LE index of each non-zero byte) + "," + base64(those bytes)
// whichever is shorter. Returns the game's configuration once installed.
((options) => {
  if (window.__dino) return window.__dino.config();
  const r = Runner.getInstance();
  const stepped = options.clock !== 'realtime';
  const realCancel = window.cancelAnimationFrame.bind(window);
  if (r.raqId) realCancel(r.raqId);  // the idle blink loop would run a second update loop
  r.raqId = 0;
  r.updatePending = false;

  let seed = 1;
  Math.random = () => {  // mulberry32
    seed = (seed + 0x6D2B79F5) | 0;
    let t = seed;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };

  // A dyadic frame length: T0 + ticks * FRAME_MS is exact, so frame deltas never wobble.
  const FRAME_MS = 68267 / 4096;
  const T0 = 1048576;
  let ticks = 0;
  let queue = new Map();
  if (stepped) {
    performance.now = () => T0 + ticks * FRAME_MS;
    let nextId = 1;
    window.requestAnimationFrame = (cb) => { const id = nextId++; queue.set(id, cb); return id; };
    window.cancelAnimationFrame = (id) => { queue.delete(id); };
  }
  const tick = () => {
    ticks++;
    const due = queue;
    queue = new Map();
    const now = performance.now();
    for (const cb of due.values()) cb(now);
  };
  // Game frames: the virtual ticks when stepped, the game's own updates in real time.
  let updates = 0;
  const update = r.update;
  r.update = function () { updates++; return update.apply(this, arguments); };
  const frames = () => (stepped ? ticks : updates);
  let episodeStart = 0;

  // Blur or a hidden page would pause the game; the HI score would change pixels.
  r.onVisibilityChange = () => {};
  r.distanceMeter.drawHighScore = () => {};
  // When stepped, only this harness starts the game, never the intro's CSS animation event.
  const startGame = r.startGame.bind(r);
  if (stepped) r.startGame = () => {};

  const canvas = r.canvas;
  const ctx = r.canvasCtx;
  const W = canvas.width, H = canvas.height;
  // Nothing on screen needs the canvas: off the page it is never composited, which
  // takes most of the work off the browser's compositor. The game draws into it alike.
  canvas.remove();
  // Night mode stays the game's own (r.inverted, the moon and stars on the canvas); only
  // the page's CSS inversion that shows it is off: its filter on the whole page cost the
  // compositor ~1.8 ms per step, and the canvas's pixels never depended on it.
  const style = document.createElement('style');
  style.textContent = 'html, body { filter: none !important; transition: none !important; }';
  document.head.appendChild(style);

  const [RX, RY, RW, RH] = options.region || [0, 0, W, H];
  if (RW % 8 || RX < 0 || RY < 0 || RX + RW > W || RY + RH > H) {
    throw new Error(`bad frame region ${[RX, RY, RW, RH]} for a ${W}x${H} canvas`);
  }
  const NB = (RW * RH) >> 3;
  const packed = new Uint8Array(NB);
  const index = new Uint16Array(NB);
  const value = new Uint8Array(NB);
  const b64 = (bytes) => {
    let s = '';
    for (let o = 0; o < bytes.length; o += 8192) {
      s += String.fromCharCode.apply(null, bytes.subarray(o, o + 8192));
    }
    return btoa(s);
  };
  const frame = () => {
    const px = new Uint32Array(ctx.getImageData(RX, RY, RW, RH).data.buffer);
    let m = 0;
    for (let o = 0, i = 0; o < NB; o++, i += 8) {  // alpha is the top byte of each pixel
      const b = ((px[i] >>> 31) << 7) | ((px[i + 1] >>> 31) << 6) | ((px[i + 2] >>> 31) << 5) |
        ((px[i + 3] >>> 31) << 4) | ((px[i + 4] >>> 31) << 3) | ((px[i + 5] >>> 31) << 2) |
        ((px[i + 6] >>> 31) << 1) | (px[i + 7] >>> 31);
      packed[o] = b;
      if (b) { index[m] = o; value[m] = b; m++; }
    }
    if (3 * m < NB) {
      return 's' + b64(new Uint8Array(index.buffer, 0, 2 * m)) + ',' + b64(value.subarray(0, m));
    }
    return 'b' + b64(packed);
  };

  const state = (withFrame) => {
    const t = r.tRex;
    const obstacles = r.horizon.obstacles.map((o) => [
      o.typeConfig.type, o.xPos, o.yPos, o.width, o.typeConfig.height, o.speedOffset || 0]);
    return [
      r.crashed ? 1 : 0,
      r.distanceMeter.getActualDistance(Math.ceil(r.distanceRan)),
      r.currentSpeed, r.distanceRan, frames() - episodeStart,
      [t.xPos, t.yPos, t.jumping ? 1 : 0, t.ducking ? 1 : 0, t.speedDrop ? 1 : 0,
        t.ducking ? t.config.widthDuck : t.config.width],
      obstacles,
      withFrame ? frame() : null,
      r.inverted ? 1 : 0,
    ];
  };

  const groundSource = r.horizon.horizonLines.map((line) => line.sourceXPos.slice());
  const firstStart = (introFrames) => {
    // First episode only: play the intro (a jump) as the game itself would.
    r.loadSounds();
    r.setPlayStatus(true);
    r.update();
    r.tRex.startJump(r.currentSpeed);
    if (!stepped) return;
    // The intro ends once the dino has walked in; the cap only guards a changed game.
    for (let i = 0; i < introFrames && !(r.playingIntro &&
         r.tRex.xPos >= r.tRex.config.startXPos); i++) tick();
    r.containerEl.style.webkitAnimation = '';
    startGame();
  };
  let starting = false;
  // Returns the first state of a new episode, or null while the real-time intro plays
  // (call again until it returns a state).
  const reset = (newSeed, introFrames) => {
    seed = newSeed | 0;
    if (!r.activated) {
      if (!starting) { starting = true; firstStart(introFrames); }
      if (!r.activated) return null;
    }
    // Every episode starts from restart(), with the same clouds, ground and history.
    if (!r.crashed) r.gameOver();
    seed = newSeed | 0;
    r.horizon.clouds = [];
    r.horizon.obstacleHistory = [];
    r.horizon.horizonLines.forEach((line, i) => { line.sourceXPos = groundSource[i].slice(); });
    episodeStart = frames();
    r.restart();
    return state(true);
  };

  // 0: nothing (stand up if ducking), 1: jump, 2: duck on the ground / fast fall in the air,
  // as a held key would: the fall starts once (setSpeedDrop again would reset its speed).
  const act = (action) => {
    const t = r.tRex;
    if (action === 1) {
      if (t.ducking) t.setDuck(false);
      if (!t.jumping) t.startJump(r.currentSpeed);
    } else if (action === 2) {
      if (t.jumping) { if (!t.speedDrop) t.setSpeedDrop(); }
      else if (!t.ducking) t.setDuck(true);
    } else if (t.ducking) {
      t.setDuck(false);
    }
  };
  const step = (action, k, withFrame) => {
    if (r.crashed) return state(withFrame);
    act(action);
    if (stepped) for (let i = 0; i < k && !r.crashed; i++) tick();
    return state(withFrame);
  };

  const config = () => ({
    config: Object.assign({}, r.config),
    hasSlowdown: r.hasSlowdown, hasAudioCues: r.hasAudioCues, isDarkMode: r.isDarkMode,
    obstacleTypes: r.horizon.obstacleTypes.map((t) => t.type),
    clock: stepped ? 'stepped' : 'realtime',
    width: W, height: H, region: [RX, RY, RW, RH],
  });

  window.__dino = { reset, step, state, config, frame };
  return config();
})
