// Drive the live page in headless Chromium: connect, type a sentence, play the dialogue.
// Prints JSON: console errors, page errors, failed requests, the page's state, whether the
// avatar canvas changed over time. Usage: node live_page.mjs <url> (from a folder whose
// node_modules holds puppeteer-core and @sparticuz/chromium).
import chromium from "@sparticuz/chromium";
import puppeteer from "puppeteer-core";

const url = process.argv[2];
const browser = await puppeteer.launch({
  args: [...chromium.args, "--disable-background-networking"],
  executablePath: await chromium.executablePath(),
  headless: true,
});
const sleep = (ms) => new Promise((done) => setTimeout(done, ms));
try {
  const page = await browser.newPage();
  const consoleErrors = [], pageErrors = [], failed = [];
  page.on("console", (m) => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("pageerror", (e) => pageErrors.push(String(e)));
  page.on("requestfailed", (r) => failed.push(`${r.url()} ${r.failure()?.errorText}`));
  const response = await page.goto(url, { waitUntil: "load", timeout: 60000 });
  await page.waitForFunction(() => window.gesturebot && window.gesturebot.steps >= 3,
                             { timeout: 60000 });
  const canvas = () => page.evaluate(() => document.getElementById("avatar").toDataURL());
  const before = await canvas();
  await page.click("#say");
  await page.waitForFunction(
    () => window.gesturebot.frames.some((f) => f.mode === "speaking"), { timeout: 60000 });
  await sleep(800);
  const during = await canvas();
  await page.click("#dialogue");
  await page.waitForFunction(() => window.gesturebot.steps >= 25, { timeout: 60000 });
  const state = await page.evaluate(() => {
    const s = window.gesturebot;
    return { steps: s.steps, dropped: s.dropped, errors: s.errors, drawn: s.drawn,
             closed: s.closed || null, lastError: s.lastError || null, keys: s.keys.length,
             modes: [...new Set(s.frames.map((f) => f.mode))] };
  });
  console.log(JSON.stringify({ status: response && response.status(), consoleErrors, pageErrors,
                               failed, state, canvasChanged: before !== during }));
} finally {
  await browser.close();
}
