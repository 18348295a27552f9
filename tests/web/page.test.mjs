// carmd's web page in a real headless Chromium (Debian's chromium, driven by
// playwright-core): the page loads with no console errors, the preview shows
// frames that change, the device table lists the simulator's devices, a change
// without the token is refused, and the encoding chosen on the page is the
// encoding of the next recorded frames. Leaves a screenshot in the build folder.
// Usage: node page.test.mjs CARMD_BIN BUILD_DIR. Exit 77: cannot start, with why.
import { spawn } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import assert from 'node:assert/strict';

const [carmd, buildDir] = process.argv.slice(2);
const chromiumPath = '/usr/bin/chromium';
function skip(why) { console.log('SKIP: ' + why); process.exit(77); }
if (!fs.existsSync(chromiumPath)) skip('no ' + chromiumPath + ' (Debian package chromium; scripts/setup.sh installs it)');
let chromium;
try {
  ({ chromium } = await import('playwright-core'));
} catch (e) {
  skip('playwright-core is not installed in tests/web (scripts/setup.sh runs npm ci there): ' + e.message);
}

const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'carmd-web-'));
const tokenFile = path.join(dir, 'token');
const log = fs.openSync(path.join(dir, 'log.txt'), 'w');
const daemon = spawn(carmd, ['run', '--sim', '--set', 'run.pacing="realtime"', '--set', 'http.port=0',
  '--set', `http.token_file="${tokenFile}"`, '--record', path.join(dir, 'rec')], { stdio: ['ignore', log, log] });
let exitCode = null;
const exited = new Promise((resolve) => daemon.on('exit', (code) => { exitCode = code; resolve(code); }));
const logText = () => fs.readFileSync(path.join(dir, 'log.txt'), 'utf8');
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
// Waits for a condition of the run (never a fixed time); the limit only ends a hung test.
async function until(what, fn, limitMs = 300000) {
  const end = Date.now() + limitMs;
  for (;;) {
    const v = await fn();
    if (v) return v;
    if (exitCode !== null) throw new Error(`carmd ended (${exitCode}) while waiting for ${what}\n${logText()}`);
    if (Date.now() > end) throw new Error('gave up waiting for ' + what + '\n' + logText());
    await sleep(100);
  }
}

let browser;
try {
  const port = await until('the API to listen', () => {
    const m = logText().match(/web page and API on http:\/\/127\.0\.0\.1:(\d+)\//);
    return m && Number(m[1]);
  });
  const base = `http://127.0.0.1:${port}`;
  const status = async () => (await fetch(base + '/api/status')).json();

  browser = await chromium.launch({
    executablePath: chromiumPath,
    args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run', '--disable-background-networking',
           '--disable-component-update', '--disable-sync'],
  });
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const consoleErrors = [];
  // A 503 of /api/frame.jpg is "no preview made yet" (a slow machine's first
  // seconds): the page waits and asks again; it is neither an error nor a refusal.
  const previewNotYet = (text) => /503/.test(text) && /frame\.jpg/.test(text);
  page.on('console', (m) => {
    const where = m.location() ? m.location().url || '' : '';
    if (m.type() === 'error' && !previewNotYet(m.text() + ' ' + where)) consoleErrors.push(m.text() + ' ' + where);
  });
  page.on('pageerror', (e) => consoleErrors.push('page error: ' + e.message));
  const refused = [];
  page.on('response', (r) => {
    if (r.status() >= 400 && !(r.status() === 503 && r.url().includes('/api/frame.jpg'))) refused.push(r.status() + ' ' + r.url());
  });

  await page.goto(base + '/');
  // The preview: a frame, then a different one.
  const seqOf = () => page.$eval('#preview', (img) => img.dataset.seq);
  const first = await until('a preview frame', async () => Number(await seqOf()) || 0);
  const shot1 = await page.locator('#preview').screenshot();
  const second = await until('a newer preview frame', async () => (Number(await seqOf()) > first ? Number(await seqOf()) : 0));
  const shot2 = await page.locator('#preview').screenshot();
  assert.ok(second > first);
  assert.notDeepEqual(shot1, shot2, 'the preview shows the same picture for two frames');
  // The device table: the simulator's devices, running.
  for (const role of ['capture', 'angulation', 'mirror']) {
    await until(`device ${role} running in the table`, () =>
      page.$eval(`#devices tr[data-role="${role}"] td:nth-child(3)`, (td) => td.textContent === 'running').catch(() => false));
  }
  await until('the plots and angulation', () => page.$eval('#angulation', (t) => t.rows.length > 0));
  assert.deepEqual(consoleErrors, [], 'console errors while loading: ' + consoleErrors.join('; '));

  // Without the token: refused, nothing changes.
  await page.fill('#token', '');
  await page.selectOption('#encoding', 'GRAY');
  await until('the refusal on the page', () => page.$eval('#control-result', (p) => p.dataset.status === '401'));
  assert.equal((await status()).encoding, 'RGB');
  assert.deepEqual(refused.filter((r) => !r.startsWith('401 ')), []);
  assert.equal(refused.length, 1, 'expected exactly the one refused POST: ' + refused.join('; '));

  // With the token (as the operator pastes it): the next frames are drawn in HSI.
  await page.fill('#token', fs.readFileSync(tokenFile, 'utf8').trim());
  await page.dispatchEvent('#token', 'change');
  await page.selectOption('#encoding', 'HSI');
  await until('the change accepted', () => page.$eval('#control-result', (p) => p.dataset.status === '200'));
  await until('HSI frames', async () => (await status()).encoding === 'HSI');
  await until('the page to show HSI', () => page.$eval('body', (b) => b.dataset.encoding === 'HSI'));
  await page.screenshot({ path: path.join(buildDir, 'web-page.png'), fullPage: true });
  const lateErrors = consoleErrors.filter((e) => !e.includes('401'));
  assert.deepEqual(lateErrors, [], 'console errors: ' + lateErrors.join('; '));

  daemon.kill('SIGTERM');
  assert.equal(await exited, 0, 'carmd did not stop cleanly\n' + logText());
  const frames = fs.readFileSync(path.join(dir, 'rec', 'frames.jsonl'), 'utf8').trim().split('\n').map(JSON.parse);
  const firstHsi = frames.findIndex((f) => f.encoding === 'HSI');
  assert.ok(firstHsi > 0, 'no HSI frame recorded');
  assert.equal(frames[0].encoding, 'RGB');
  assert.ok(frames.slice(firstHsi).every((f) => f.encoding === 'HSI'), 'a frame after the change is not HSI');
  assert.ok(frames.every((f) => f.encoding !== 'GRAY'), 'the refused change reached a frame');
  console.log(`ok: preview frames ${first} -> ${second}, ${frames.length} frames recorded, HSI from frame ${firstHsi}; ` +
              `screenshot ${path.join(buildDir, 'web-page.png')}`);
} finally {
  if (browser) await browser.close();
  if (exitCode === null) daemon.kill('SIGKILL');
  fs.rmSync(dir, { recursive: true, force: true });
}
