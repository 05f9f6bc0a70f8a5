// charanim edit: the session's first requests, started while the page's modules (three.js, about 2 MB of
// JavaScript) are parsed, so that the server's answers are there when edit.js runs. A classic script
// (not a module), loaded before them; edit.js takes these answers over (window.editEarly).
"use strict";
(() => {
  const json = { method: "POST", headers: { "Content-Type": "application/json" } };
  const claim = fetch("api/claim", { ...json, body: "{}" });
  const scene = fetch("api/scene");
  const solve = claim.then(async (res) => {
    if (!res.ok) return null;
    const { tab } = await res.clone().json();
    return fetch("api/solve", { ...json, body: JSON.stringify({ tab }) });
  });
  // a failed request is edit.js's to report: keep the promises from rejecting unhandled
  for (const p of [claim, scene, solve]) p.catch(() => null);
  window.editEarly = { claim, scene, solve, at: performance.now() };
})();
