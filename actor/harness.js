// Installed into chrome://dino by actor/browser.py. It replaces the page's clock, frame
// scheduler and random numbers so that the browser's own game advances only when
// stepped, identically for the same seed and actions. Returns true once installed.
(() => {
  if (window.__dino) return true;
  const r = Runner.getInstance();
  const realCancel = window.cancelAnimationFrame.bind(window);
  if (r.raqId) realCancel(r.raqId);  // the idle blink loop would run a second update loop
  r.raqId = 0;
  r.updatePending = false;

  // A dyadic frame length: T0 + ticks * FRAME_MS is exact, so frame deltas never wobble.
  const FRAME_MS = 68267 / 4096;
  const T0 = 1048576;
  let ticks = 0;
  performance.now = () => T0 + ticks * FRAME_MS;

  let seed = 1;
  Math.random = () => {  // mulberry32
    seed = (seed + 0x6D2B79F5) | 0;
    let t = seed;
    t = Math.imul(t ^ (t >>> 15), t | 1);
    t ^= t + Math.imul(t ^ (t >>> 7), t | 61);
    return ((t ^ (t >>> 14)) >>> 0) / 4294967296;
  };

  let queue = new Map();
  let nextId = 1;
  window.requestAnimationFrame = (cb) => { const id = nextId++; queue.set(id, cb); return id; };
  window.cancelAnimationFrame = (id) => { queue.delete(id); };
  const tick = () => {
    ticks++;
    const due = queue;
    queue = new Map();
    const now = performance.now();
    for (const cb of due.values()) cb(now);
  };

  // Blur or a hidden page would pause the game; the HI score would change pixels.
  r.onVisibilityChange = () => {};
  r.distanceMeter.drawHighScore = () => {};
  // Only this harness starts the game, never the intro's real-time CSS animation event.
  const startGame = r.startGame.bind(r);
  r.startGame = () => {};

  const groundSource = r.horizon.horizonLines.map((line) => line.sourceXPos.slice());
  const canvas = r.canvas;
  const ctx = r.canvasCtx;
  const W = canvas.width, H = canvas.height;
  const packed = new Uint8Array((W * H) >> 3);

  // The picture is the alpha channel alone (0 or 255): send it as one bit per pixel.
  const frame = () => {
    const px = ctx.getImageData(0, 0, W, H).data;
    for (let o = 0, i = 3; o < packed.length; o++) {
      let b = 0;
      for (let k = 0; k < 8; k++, i += 4) b = (b << 1) | (px[i] >= 128 ? 1 : 0);
      packed[o] = b;
    }
    let s = '';
    for (let o = 0; o < packed.length; o += 8192) {
      s += String.fromCharCode.apply(null, packed.subarray(o, o + 8192));
    }
    return btoa(s);
  };

  const state = (withFrame) => {
    const t = r.tRex;
    const obstacles = r.horizon.obstacles.map((o) => [
      o.typeConfig.type, o.xPos, o.yPos, o.width, o.typeConfig.height, o.speedOffset || 0]);
    return [
      r.crashed ? 1 : 0,
      r.distanceMeter.getActualDistance(Math.ceil(r.distanceRan)),
      r.currentSpeed, r.distanceRan, ticks,
      [t.xPos, t.yPos, t.jumping ? 1 : 0, t.ducking ? 1 : 0],
      obstacles,
      withFrame ? frame() : null,
    ];
  };

  const reset = (newSeed, introFrames) => {
    seed = newSeed | 0;
    if (!r.activated) {
      // First episode only: play the intro (a jump), then start as the game itself would.
      r.loadSounds();
      r.setPlayStatus(true);
      r.update();
      r.tRex.startJump(r.currentSpeed);
      // The intro ends once the dino has walked in; the cap only guards a changed game.
      for (let i = 0; i < introFrames && !(r.playingIntro &&
           r.tRex.xPos >= r.tRex.config.startXPos); i++) tick();
      r.containerEl.style.webkitAnimation = '';
      startGame();
    }
    // Every episode starts from restart(), with the same clouds, ground and history.
    if (!r.crashed) r.gameOver();
    seed = newSeed | 0;
    r.horizon.clouds = [];
    r.horizon.obstacleHistory = [];
    r.horizon.horizonLines.forEach((line, i) => { line.sourceXPos = groundSource[i].slice(); });
    r.restart();
    return state(true);
  };

  const step = (action, k, withFrame) => {
    const t = r.tRex;
    if (action === 1) {
      if (t.ducking) t.setDuck(false);
      if (!t.jumping) t.startJump(r.currentSpeed);
    } else if (action === 2) {
      if (t.jumping) t.setSpeedDrop();
      else if (!t.ducking) t.setDuck(true);
    } else if (t.ducking) {
      t.setDuck(false);
    }
    for (let i = 0; i < k && !r.crashed; i++) tick();
    return state(withFrame);
  };

  const config = () => ({
    config: Object.assign({}, r.config),
    hasSlowdown: r.hasSlowdown, hasAudioCues: r.hasAudioCues, isDarkMode: r.isDarkMode,
    width: W, height: H,
  });

  window.__dino = { reset, step, state, config };
  return true;
})()
