// The report's 3D view in a real browser (headless Chromium through playwright-core): loads a
// report.html, fails on any console error, checks that the canvas renders (not blank, the
// contour's colour where a station projects), that the layer switches and the picking work
// through the page's own controls, and saves a screenshot. A refused plan's page must say why
// before anything else, and its contour points pick without a predicted gap.
//
// Usage: node test/report.test.js REPORT.html SCREENSHOT.png [MAX_SECONDS]   (CHROMIUM=/path
// overrides /usr/bin/chromium; the 3D view must be ready within MAX_SECONDS, 10 by default).
// Exit 0 when every check passes; the failures otherwise.
import { chromium } from 'playwright-core';
import { pathToFileURL } from 'node:url';

const [report, screenshot, maxSeconds = '10'] = process.argv.slice(2);
if (!report || !screenshot) {
  console.error('usage: node test/report.test.js REPORT.html SCREENSHOT.png');
  process.exit(2);
}
const failures = [];
const check = (ok, what) => {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures.push(what);
};

const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
try {
  const page = await browser.newPage({ viewport: { width: 1280, height: 1000 } });
  const errors = [];
  page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
  page.on('pageerror', (e) => errors.push(String(e)));
  const started = Date.now();
  await page.goto(pathToFileURL(report).href);
  await page.waitForFunction(() => window.kerfReview?.ready === true, null, { timeout: 30000 });
  const seconds = (Date.now() - started) / 1000;
  check(seconds < Number(maxSeconds), `the 3D view is ready in ${seconds.toFixed(1)} s (under ${maxSeconds} s)`);
  const refused = await page.locator('.refused').count() > 0;
  if (refused) {
    const first = await page.evaluate(() => {
      const banner = document.querySelector('.refused');
      const figure = document.querySelector('svg, #kerf-3d');
      return banner.compareDocumentPosition(figure) & Node.DOCUMENT_POSITION_FOLLOWING;
    });
    check(first !== 0, `a refused plan says why first: "${await page.locator('.refused').textContent()}"`);
  }
  await page.locator('#kerf-3d').scrollIntoViewIfNeeded();

  const drawn = await page.evaluate(() => window.kerfReview.drawnShare());
  check(drawn > 0.02, `the canvas is drawn (${(100 * drawn).toFixed(1)} % of its pixels)`);

  // The contour's stations are drawn in their predicted-gap colours over the red line: at a
  // station's projected position the pixel is neither the background nor absent when the
  // contour is switched off.
  const stations = await page.evaluate(() =>
    JSON.parse(document.getElementById('kerf-scene').textContent).stations.positions.length / 3);
  check(stations > 10, `the scene has ${stations} contour stations`);
  const probe = [0, Math.floor(stations / 4), Math.floor(stations / 2), Math.floor((3 * stations) / 4)];
  const at = async () => Promise.all(probe.map(async (i) => {
    const [x, y] = await page.evaluate((k) => window.kerfReview.stationOnPage(k), i);
    return page.evaluate(([px, py]) => window.kerfReview.pixel(px, py), [x, y]);
  }));
  const box = page.locator('input[data-layer="contour"]');
  const on = await at();
  await box.uncheck();
  const off = await at();
  await box.check();
  const back = await at();
  const differs = (a, b) => a.some((p, k) => Math.abs(p[0] - b[k][0]) + Math.abs(p[1] - b[k][1]) + Math.abs(p[2] - b[k][2]) > 30);
  check(differs(on, off), `switching the contour off changes its pixels (${JSON.stringify(on)} -> ${JSON.stringify(off)})`);
  check(!differs(on, back), 'switching it on again restores them');

  // Picking through the canvas: a click on a station names it.
  const k = probe[1];
  const [x, y] = await page.evaluate((i) => window.kerfReview.stationOnPage(i), k);
  await page.mouse.click(x, y);
  const picked = await page.locator('.kerf-pick').textContent();
  const shown = (refused ? /contour point (\d+) \(no gap predicted/
    : /contour station (\d+): predicted gap -?\d+\.\d+ mm/).exec(picked ?? '');
  check(shown !== null && Math.abs(Number(shown[1]) - k) <= 2,
    `a click on station ${k} shows it (within 2 stations): "${picked}"`);

  // The colour bar names its quantity and unit.
  const bar = await page.locator('.kerf-bar-label').textContent();
  check(/ (mm|1\/mm)$/.test(bar), `the colour bar has its units: "${bar}"`);

  await page.locator('#kerf-3d').screenshot({ path: screenshot });
  check(errors.length === 0, `no console errors${errors.length ? `: ${errors.join(' | ')}` : ''}`);
} finally {
  await browser.close();
}
if (failures.length) {
  console.error(`${failures.length} check(s) failed`);
  process.exit(1);
}
