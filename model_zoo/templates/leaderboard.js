"use strict";
(() => {
  const all = (sel, root) => Array.from((root || document).querySelectorAll(sel));
  const heads = (table) => Array.from(table.tHead.rows[0].cells);
  const missing = (cell) => cell.dataset.value === undefined;
  const val = (cell, kind) => (kind === "num" ? Number(cell.dataset.value) : cell.dataset.value);
  function sortTable(table, index, dir) {
    const kind = heads(table)[index].dataset.type;
    const body = table.tBodies[0];
    const rows = Array.from(body.rows);
    const sign = dir === "ascending" ? 1 : -1;
    rows.sort((a, b) => {
      const ca = a.cells[index], cb = b.cells[index];
      if (missing(ca) !== missing(cb)) return missing(ca) ? 1 : -1;
      if (!missing(ca)) {
        const x = val(ca, kind), y = val(cb, kind);
        if (x < y) return -sign;
        if (x > y) return sign;
      }
      return Number(a.dataset.order) - Number(b.dataset.order);
    });
    rows.forEach((r) => body.appendChild(r));
    heads(table).forEach((th) => th.removeAttribute("aria-sort"));
    heads(table)[index].setAttribute("aria-sort", dir);
  }
  function setMark(cell, mark) {
    const text = cell.dataset.text;
    cell.textContent = "";
    cell.className = mark;
    if (mark) {
      const el = document.createElement(mark === "best" ? "strong" : "u");
      el.textContent = text;
      cell.appendChild(el);
    } else {
      cell.textContent = text;
    }
  }
  function remark(table) {
    heads(table).forEach((th, index) => {
      if (th.dataset.mark !== "1") return;
      const counted = Array.from(table.tBodies[0].rows).filter(
        (r) => !r.hidden && r.dataset.source === "result" && r.cells[index].dataset.text !== "-");
      const best = [...new Set(counted.map((r) => Number(r.cells[index].dataset.text)))]
        .sort((a, b) => b - a);
      for (const row of table.tBodies[0].rows) {
        const cell = row.cells[index];
        let mark = "";
        if (counted.includes(row)) {
          const v = Number(cell.dataset.text);
          if (v === best[0]) mark = "best";
          else if (best.length > 1 && v === best[1]) mark = "second";
        }
        setMark(cell, mark);
      }
    });
  }
  function applyFilter() {
    const fusions = new Set(all("input[name=fusion]:checked").map((i) => i.value));
    const paper = document.getElementById("show-paper").checked;
    for (const row of all("table.board tbody tr")) {
      row.hidden = !fusions.has(row.dataset.fusion) || (row.dataset.source === "paper" && !paper);
    }
    all("table.board").forEach(remark);
  }
  function showLevel(level) {
    for (const section of all("section.level")) section.hidden = section.dataset.level !== level;
  }
  for (const table of all("table.board")) {
    heads(table).forEach((th, index) => {
      const button = th.querySelector("button");
      if (!button) return;
      button.addEventListener("click", () => {
        const now = th.getAttribute("aria-sort");
        const first = th.dataset.type === "num" ? "descending" : "ascending";
        const dir = now === "descending" ? "ascending" : now === "ascending" ? "descending" : first;
        sortTable(table, index, dir);
      });
    });
  }
  for (const input of all("input[name=level]")) {
    input.addEventListener("change", () => { if (input.checked) showLevel(input.value); });
  }
  for (const input of all("input[name=fusion], #show-paper")) {
    input.addEventListener("change", applyFilter);
  }
  document.getElementById("controls").hidden = false;
  const checked = document.querySelector("input[name=level]:checked");
  showLevel(checked ? checked.value : "overall");
  applyFilter();
})();
