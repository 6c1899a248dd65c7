// Open a page in headless Chromium; print JSON: console errors, page errors, failed requests,
// every <img> (loaded, natural size) and every <video> (ready state, size, whether it plays).
// Usage: node check_page.mjs <url>   (run from a folder whose node_modules has the packages)
import chromium from "@sparticuz/chromium";
import puppeteer from "puppeteer-core";

const url = process.argv[2];
const browser = await puppeteer.launch({
  args: [...chromium.args, "--disable-background-networking", "--allow-file-access-from-files"],
  executablePath: await chromium.executablePath(),
  headless: true,
});
try {
  const page = await browser.newPage();
  const consoleErrors = [], pageErrors = [], failed = [];
  page.on("console", (m) => { if (m.type() === "error") consoleErrors.push(m.text()); });
  page.on("pageerror", (e) => pageErrors.push(String(e)));
  page.on("requestfailed", (r) => failed.push(`${r.url()} ${r.failure()?.errorText}`));
  const response = await page.goto(url, { waitUntil: "load", timeout: 60000 });
  const result = await page.evaluate(async () => {
    const images = [...document.images].map((i) => ({
      src: i.getAttribute("src"), complete: i.complete, width: i.naturalWidth,
      height: i.naturalHeight }));
    const videos = await Promise.all([...document.querySelectorAll("video")].map(async (v) => {
      if (v.readyState < 2) {
        await new Promise((done) => {
          v.addEventListener("loadeddata", done, { once: true });
          v.addEventListener("error", done, { once: true });
          setTimeout(done, 20000);
        });
      }
      let played = false;
      try { await v.play(); played = true; } catch (e) { played = String(e); }
      return { src: v.getAttribute("src"), readyState: v.readyState, width: v.videoWidth,
               height: v.videoHeight, duration: v.duration, error: v.error && v.error.code,
               played };
    }));
    return { title: document.title, images, videos,
             svgs: document.querySelectorAll("svg").length };
  });
  console.log(JSON.stringify({ status: response && response.status(), consoleErrors,
                               pageErrors, failed, ...result }));
} finally {
  await browser.close();
}
