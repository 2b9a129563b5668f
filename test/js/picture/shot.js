// Open the picture page in headless Chromium (puppeteer-core, the system's chromium), wait until
// the page has drawn `seconds` of data, save the screenshot.
// Usage: node shot.js PAGE_URL OUT.png [CHROMIUM]
'use strict';
const puppeteer = require('puppeteer-core');

(async () => {
  const [page_url, out, chromium] = process.argv.slice(2);
  const browser = await puppeteer.launch({ executablePath: chromium || '/usr/bin/chromium',
    headless: true, args: ['--no-sandbox', '--disable-gpu'] });
  const page = await browser.newPage();
  await page.setViewport({ width: 1400, height: 760 });
  page.on('console', (m) => console.error('page:', m.text()));
  page.on('pageerror', (e) => console.error('page error:', String(e)));
  await page.goto(page_url);
  await page.waitForFunction('window.viewDone', { timeout: 0, polling: 500 });
  console.log(JSON.stringify(await page.evaluate('window.viewDone')));
  await page.screenshot({ path: out });
  await browser.close();
})().catch((e) => { console.error(String(e)); process.exit(1); });
