'use strict';
// The page's controller: collections, uploads, library, search, players
// and the pose space, each drawn from the API's answers (api.js).

// Errors the page met, for people (the notice line) and for the browser
// tests, which fail when this is not empty.
window.motiondbErrors = [];
window.addEventListener('error', (e) => window.motiondbErrors.push(String(e.message)));
window.addEventListener('unhandledrejection', (e) => window.motiondbErrors.push(String(e.reason)));

(() => {
  const $ = (id) => document.getElementById(id);
  const el = (tag, props = {}, ...children) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(props)) {
      if (k === 'class') e.className = v;
      else if (k === 'dataset') Object.assign(e.dataset, v);
      else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
      else if (v !== undefined && v !== null && v !== false) e.setAttribute(k, v === true ? '' : v);
    }
    e.append(...children.filter((c) => c !== null && c !== undefined));
    return e;
  };
  const shortName = (name) => name.replace(/\.bvh$/i, '');
  // A clip name that may wrap after its '_' and '-' separators.
  const wrappable = (name) => {
    const out = document.createDocumentFragment();
    for (const part of shortName(name).split(/(?<=[_-])/)) out.append(part, document.createElement('wbr'));
    return out;
  };
  const fmt = (x, digits = 2) => (Number.isFinite(x) ? x.toFixed(digits) : '–');
  // Three significant digits, whole numbers from 100 up (DTW costs run from 0 to thousands).
  const sig = (x) => (!Number.isFinite(x) ? '–' : x === 0 ? '0' : Math.abs(x) >= 100 ? x.toFixed(0) : x.toPrecision(3));

  const PAGE = 20; // library clips per page
  const SETS = 8; // motion sets per search
  const MEMBERS = 6; // previews per set
  const MOMENTS = 12; // ranges per segment search
  const PLAY_FPS = 30;
  const PREVIEW_FPS = 15;
  const SAMPLE = 3000; // pose-space points

  const state = {
    collection: null,
    record: null,
    index: null,
    generation: null,
    page: 0,
    filter: '',
    answer: null,
    query: null, // {name, sourceFrameTime}
    mode: 'clips', // what a query file or Similar searches for: 'clips' or 'moments'
    playing: null, // the stored clip in the main player: {id, name, frames, frameTime}
    uploading: 0,
    shown: false, // the first collection (or none) has been shown
    positions: new Map(), // `${id}@${fps}` -> Promise of a positions answer
  };

  // A notice for people; errors also go to the list the tests read.
  function notice(text, kind = 'info') {
    const n = $('notice');
    n.textContent = text;
    n.dataset.kind = kind;
    if (kind === 'error') window.motiondbErrors.push(text);
  }

  function describe(err) {
    if (err instanceof Api.ApiError && (err.status === 401 || err.status === 403)) {
      return `${err.message} (press Key to give the server's API key)`;
    }
    return err instanceof Api.ApiError ? err.message : String(err && err.message ? err.message : err);
  }

  // ---- players and the plot -----------------------------------------

  const queryPlayer = new Player($('query-player'), {
    empty: 'Drop a query file or press Similar on a clip',
    onFrame: (_, seconds) => {
      if (state.query && state.answer && state.answer.query.path) {
        // Path point i is the query's frame i * path_stride.
        const frame = Math.round(seconds / state.query.sourceFrameTime);
        plot.setMarker(Math.floor(frame / (state.answer.query.path_stride || 1)));
      }
    },
  });
  const mainPlayer = new Player($('main-player'), {
    empty: 'Pick a clip in the library or a search result',
    onRange: () => renderRange(),
  });
  const plot = new PosePlot($('pose-plot'), { onPick: (id) => playStored(id) });

  function positionsOf(id, fps) {
    const key = `${state.collection}/${id}@${fps}`;
    if (!state.positions.has(key)) {
      const p = Api.call('clipPositions', { params: { collection: state.collection, id }, query: { fps } });
      p.catch(() => state.positions.delete(key));
      state.positions.set(key, p);
    }
    return state.positions.get(key);
  }

  // The stored clip's rig (GET .../clips/{id}): family, how it was mapped
  // onto the canonical body, joints and up axis; the title lists the
  // mapped joints.
  async function showRig(id) {
    const line = $('main-rig');
    line.textContent = '';
    line.title = '';
    try {
      const c = await Api.call('getClip', { params: { collection: state.collection, id } });
      const r = c.rig;
      line.textContent = r
        ? `Rig: ${r.family}, mapped by ${r.method} · ${r.joints} joints · ${r.up_axis.toUpperCase()}-up`
        : `Rig: not mapped (${c.rig_error || 'unknown'})`;
      if (r) line.title = Object.entries(r.mapped).map(([k, v]) => `${k}: ${v}`).join('\n');
    } catch (err) {
      line.textContent = `Rig: ${describe(err)}`;
    }
  }

  /** Plays a stored clip in the main player; with a range, only that range. */
  async function playStored(id, range = null) {
    const collection = state.collection;
    showRig(id);
    try {
      const d = await positionsOf(id, PLAY_FPS);
      if (collection !== state.collection) return;
      state.playing = { id, name: d.name, frames: d.source_frames, frameTime: d.source_frame_time };
      mainPlayer.load(d, shortName(d.name));
      mainPlayer.setRange(range);
      mainPlayer.play();
      $('main-name').textContent = shortName(d.name);
      $('main-name').title = d.name;
      for (const b of document.querySelectorAll('.preview[aria-current], .moment[aria-current]')) b.removeAttribute('aria-current');
      for (const b of document.querySelectorAll(`.preview[data-id="${id}"]`)) b.setAttribute('aria-current', 'true');
      if (range) {
        const hit = `.moment[data-id="${id}"][data-start="${range.start}"][data-end="${range.end}"]`;
        for (const b of document.querySelectorAll(hit)) b.setAttribute('aria-current', 'true');
      }
    } catch (err) {
      notice(`Cannot play the clip: ${describe(err)}`, 'error');
    }
  }

  // ---- a range of the playing clip -------------------------------------

  const seconds = (frames) => frames * state.playing.frameTime;

  function renderRange() {
    const p = state.playing;
    const r = mainPlayer.range;
    for (const id of ['range-start', 'range-end', 'find-moments']) $(id).disabled = !p || !mainPlayer.motion;
    $('range-clear').disabled = !p || !r;
    const label = $('range-label');
    if (!p) label.textContent = 'Drag on the timeline or set start and end';
    else if (!r) label.textContent = 'Whole clip';
    else label.textContent = `Frames ${r.start}–${r.end} · ${fmt(seconds(r.start))}–${fmt(seconds(r.end))} s`;
  }

  // Start at the frame shown (the end moves to the clip's end if it would
  // come first); the end is exclusive, so "Set end" keeps the frame shown.
  $('range-start').addEventListener('click', () => {
    const f = mainPlayer.sourceFrame;
    const r = mainPlayer.range;
    mainPlayer.setRange({ start: f, end: r && r.end > f ? r.end : state.playing.frames });
  });
  $('range-end').addEventListener('click', () => {
    const end = Math.min(state.playing.frames, mainPlayer.sourceFrame + mainPlayer.stride);
    const r = mainPlayer.range;
    mainPlayer.setRange({ start: r && r.start < end ? r.start : 0, end });
  });
  $('range-clear').addEventListener('click', () => mainPlayer.setRange(null));
  $('find-moments').addEventListener('click', () => {
    const p = state.playing;
    if (p) searchMomentsOf(p, mainPlayer.range);
  });

  // ---- collections --------------------------------------------------

  async function loadCollections(select) {
    const { collections } = await Api.call('listCollections');
    const s = $('collection-select');
    s.replaceChildren(...collections.map((c) => el('option', { value: c.name }, `${c.name} (${c.clips})`)));
    if (!collections.length) {
      s.append(el('option', { value: '' }, 'none yet'));
      s.disabled = true;
    } else {
      s.disabled = false;
    }
    const stored = localStorage.getItem('motiondb.collection');
    const want = [select, state.collection, stored].find((n) => n && collections.some((c) => c.name === n));
    const name = want || (collections[0] && collections[0].name) || null;
    if (name) s.value = name;
    if (name !== state.collection || !state.shown) await selectCollection(name);
    if (!name) notice('Drop .bvh files to start (they go into a new collection, default), or type a name and press Create.');
  }

  async function selectCollection(name) {
    state.shown = true;
    state.collection = name;
    state.record = null;
    state.index = null;
    state.generation = null;
    state.page = 0;
    state.answer = null;
    state.query = null;
    state.playing = null;
    state.positions.clear();
    if (name) localStorage.setItem('motiondb.collection', name);
    $('results').replaceChildren();
    $('moments').replaceChildren();
    $('search-summary').textContent = '';
    queryPlayer.clear('Drop a query file or press Similar on a clip');
    mainPlayer.clear('Pick a clip in the library or a search result');
    $('query-name').textContent = '';
    $('main-name').textContent = '';
    $('main-rig').textContent = '';
    plot.setPoints([], 'Shown once the index is ready');
    plot.setPath(null);
    $('plot-legend').textContent = '';
    for (const id of ['axis-x', 'axis-y']) {
      $(id).replaceChildren();
      $(id).disabled = true;
    }
    await refreshCollection();
    await refreshLibrary();
    pollIndex();
  }

  async function refreshCollection() {
    if (!state.collection) {
      renderFacts(null);
      return;
    }
    try {
      state.record = await Api.call('getCollection', { params: { collection: state.collection } });
    } catch (err) {
      state.record = null;
      if (err.status !== 404) notice(`Cannot read the collection: ${describe(err)}`, 'error');
    }
    renderFacts(state.record);
    const opt = [...$('collection-select').options].find((o) => o.value === state.collection);
    if (opt && state.record) opt.textContent = `${state.collection} (${state.record.clips})`;
  }

  function renderFacts(r) {
    $('fact-clips').textContent = r ? r.clips.toLocaleString() : '–';
    $('fact-frames').textContent = r ? r.frames.toLocaleString() : '–';
    const sk = $('fact-skeleton');
    if (r && r.skeleton) {
      sk.textContent = `${r.skeleton.joints} joints`;
      sk.title = r.skeleton.names.join(', ');
    } else {
      sk.textContent = r ? 'set by the first clip' : '–';
      sk.title = '';
    }
  }

  $('collection-select').addEventListener('change', (e) => selectCollection(e.target.value));
  $('collection-form').addEventListener('submit', async (e) => {
    e.preventDefault();
    const input = $('new-collection');
    const name = input.value.trim();
    if (!name) {
      input.focus();
      return;
    }
    try {
      await Api.call('putCollection', { params: { collection: name } });
      input.value = '';
      notice(`Collection ${name} is ready for uploads.`);
      await loadCollections(name);
    } catch (err) {
      notice(`Cannot create ${name}: ${describe(err)}`, 'error');
    }
  });

  // ---- index state ---------------------------------------------------

  let pollTimer = null;
  async function pollIndex() {
    clearTimeout(pollTimer);
    const name = state.collection;
    let s = null;
    if (name) {
      try {
        s = await Api.call('indexStatus', { params: { collection: name } });
      } catch (err) {
        if (err.status !== 404) notice(`Cannot read the index state: ${describe(err)}`, 'error');
      }
    }
    if (name !== state.collection) return; // the user switched meanwhile
    state.index = s;
    renderIndex(s);
    if (s && s.generation !== null && s.generation !== state.generation) {
      state.generation = s.generation;
      loadPoseSpace();
      if (state.record && state.record.clips !== s.clips) refreshCollection();
    }
    const busy = s && (s.state === 'queued' || s.state === 'building' || s.stale);
    pollTimer = setTimeout(pollIndex, busy || state.uploading ? 400 : 3000);
  }

  function renderIndex(s) {
    const box = $('index-box');
    const bar = $('index-progress');
    const label = $('index-label');
    box.dataset.state = s ? s.state : 'none';
    box.dataset.stale = s && s.stale ? 'true' : 'false';
    $('rebuild').disabled = !s || !state.record || state.record.clips < 2;
    if (!s) {
      label.textContent = state.collection ? 'no index' : 'no collection';
      bar.value = 0;
      return;
    }
    const pct = (x) => `${Math.round(100 * x)}%`;
    if (s.state === 'building') {
      bar.value = s.progress || 0;
      label.textContent = `building: ${s.stage || ''} ${pct(s.progress || 0)}`;
    } else if (s.state === 'queued') {
      bar.removeAttribute('value'); // indeterminate
      label.textContent = 'queued';
    } else if (s.state === 'ready') {
      bar.value = 1;
      label.textContent = `ready · generation ${s.generation}${s.kind === 'incremental' ? ` (+${s.since_full_build.added} −${s.since_full_build.removed} since the full build)` : ''} · ${s.sets} sets${s.stale ? ' · update pending' : ''}`;
    } else if (s.state === 'failed') {
      bar.value = 0;
      label.textContent = `failed: ${s.last_error || 'see the server log'}`;
    } else {
      bar.value = 0;
      label.textContent = 'empty: an index needs 2 clips';
    }
  }

  $('api-key').addEventListener('click', () => {
    const key = window.prompt('API key (empty to forget it):', Api.apiKey());
    if (key === null) return;
    Api.setApiKey(key.trim());
    notice(key.trim() ? 'API key saved in this browser; reloading' : 'API key forgotten', 'info');
    window.location.reload();
  });

  $('rebuild').addEventListener('click', async () => {
    try {
      await Api.call('rebuild', { params: { collection: state.collection } });
      pollIndex();
    } catch (err) {
      notice(`Cannot rebuild: ${describe(err)}`, 'error');
    }
  });

  // ---- upload --------------------------------------------------------

  function fileRow(file) {
    const bar = el('progress', { max: String(Math.max(1, file.size)), value: '0', 'aria-label': `${file.name} upload` });
    const result = el('span', { class: 'result' }, 'waiting');
    const li = el('li', { dataset: { status: 'waiting' } }, el('span', { class: 'file-name', title: file.name }, file.name), bar, result);
    return { li, bar, result };
  }

  // The first upload on a fresh server needs no collection first: it goes
  // into one named `default`, created (an empty PUT keeps the settings of
  // one that exists) and selected.
  const FIRST_COLLECTION = 'default';

  async function uploadFiles(files) {
    if (!state.collection) {
      try {
        await Api.call('putCollection', { params: { collection: FIRST_COLLECTION } });
      } catch (err) {
        notice(`Cannot create the collection ${FIRST_COLLECTION}: ${describe(err)}`, 'error');
        return;
      }
      await loadCollections(FIRST_COLLECTION);
      notice(`No collection was picked: the files go into a new collection, ${FIRST_COLLECTION}.`);
    }
    const collection = state.collection;
    const list = $('upload-list');
    const rows = files.map((f) => ({ file: f, ...fileRow(f) }));
    list.prepend(...rows.map((r) => r.li));
    const total = files.reduce((n, f) => n + Math.max(1, f.size), 0);
    const sent = new Map();
    let done = 0;
    const batch = $('batch-progress');
    $('batch').hidden = false;
    const update = () => {
      batch.max = total;
      batch.value = [...sent.values()].reduce((a, b) => a + b, 0);
      $('batch-label').textContent = `${done} of ${files.length} files done`;
    };
    update();
    state.uploading += 1;
    pollIndex();

    const one = async (r) => {
      const set = (status, text) => {
        r.li.dataset.status = status;
        r.result.textContent = text;
      };
      if (!/\.bvh$/i.test(r.file.name)) {
        set('skipped', 'skipped: not a .bvh file');
        return;
      }
      set('sending', 'sending');
      try {
        const { status, body } = await Api.send('uploadClip', {
          params: { collection },
          query: { name: r.file.name },
          file: r.file,
          onProgress: (loaded) => {
            r.bar.value = loaded;
            sent.set(r, loaded);
            update();
          },
        });
        if (status === 201) set('stored', `stored · ${body.frames} frames`);
        else set('duplicate', `duplicate of ${body.name}`);
      } catch (err) {
        set('rejected', `rejected: ${describe(err)}`);
      } finally {
        r.bar.value = r.bar.max;
        sent.set(r, Math.max(1, r.file.size));
        done += 1;
        update();
      }
    };
    // Two at a time: the server parses on its blocking pool anyway, and
    // each file gets its own answer (a multipart request is all or nothing).
    const queue = [...rows];
    await Promise.all([0, 1].map(async () => {
      while (queue.length) await one(queue.shift());
    }));
    state.uploading -= 1;
    if (collection !== state.collection) return;
    const counts = rows.reduce((m, r) => ({ ...m, [r.li.dataset.status]: (m[r.li.dataset.status] || 0) + 1 }), {});
    const parts = Object.entries(counts).map(([k, n]) => `${n} ${k}`);
    notice(`Upload finished: ${parts.join(', ')}.`, counts.rejected ? 'warn' : 'info');
    await loadCollections(collection);
    await refreshCollection();
    await refreshLibrary();
    pollIndex();
  }

  function dropZone(zone, onFiles) {
    zone.addEventListener('dragover', (e) => {
      e.preventDefault();
      zone.classList.add('over');
    });
    zone.addEventListener('dragleave', () => zone.classList.remove('over'));
    zone.addEventListener('drop', (e) => {
      e.preventDefault();
      zone.classList.remove('over');
      const files = [...(e.dataTransfer ? e.dataTransfer.files : [])];
      if (files.length) onFiles(files);
    });
  }

  dropZone($('upload-drop'), uploadFiles);
  $('upload-input').addEventListener('change', (e) => {
    const files = [...e.target.files];
    e.target.value = '';
    if (files.length) uploadFiles(files);
  });

  // ---- library -------------------------------------------------------

  async function refreshLibrary() {
    const list = $('library-list');
    if (!state.collection || !state.record) {
      list.replaceChildren(el('li', { class: 'muted' }, state.collection ? 'No clips yet: upload some.' : 'No collection.'));
      $('library-count').textContent = '';
      $('page-label').textContent = '';
      $('page-prev').disabled = true;
      $('page-next').disabled = true;
      return;
    }
    let page;
    try {
      page = await Api.call('listClips', {
        params: { collection: state.collection },
        query: { limit: PAGE, offset: state.page * PAGE, name: state.filter },
      });
    } catch (err) {
      notice(`Cannot list clips: ${describe(err)}`, 'error');
      return;
    }
    const pages = Math.max(1, Math.ceil(page.total / PAGE));
    if (state.page >= pages && state.page > 0) {
      state.page = pages - 1;
      return refreshLibrary();
    }
    $('library-count').textContent = state.filter ? `${page.total} matching` : `${page.total}`;
    const first = page.total ? page.offset + 1 : 0;
    $('page-label').textContent = `${first}–${page.offset + page.clips.length} of ${page.total}`;
    $('page-prev').disabled = state.page === 0;
    $('page-next').disabled = state.page + 1 >= pages;
    if (!page.clips.length) {
      list.replaceChildren(el('li', { class: 'muted' }, state.filter ? 'No clip matches.' : 'No clips yet: upload some.'));
      return;
    }
    list.replaceChildren(
      ...page.clips.map((c) =>
        el(
          'li',
          { dataset: { id: c.id } },
          el(
            'button',
            { type: 'button', class: 'clip', title: c.name, onclick: () => playStored(c.id) },
            el('span', { class: 'clip-name' }, wrappable(c.name)),
            el('span', { class: 'muted' }, `${c.frames} frames · ${fmt(c.duration_s, 1)} s`),
          ),
          el('button', { type: 'button', class: 'quiet similar', dataset: { name: c.name }, 'aria-label': similarLabel(c.name), onclick: () => searchSimilar(c) }, 'Similar'),
        ),
      ),
    );
  }

  let filterTimer = null;
  $('library-filter').addEventListener('input', (e) => {
    clearTimeout(filterTimer);
    filterTimer = setTimeout(() => {
      state.filter = e.target.value.trim();
      state.page = 0;
      refreshLibrary();
    }, 250);
  });
  $('page-prev').addEventListener('click', () => {
    state.page = Math.max(0, state.page - 1);
    refreshLibrary();
  });
  $('page-next').addEventListener('click', () => {
    state.page += 1;
    refreshLibrary();
  });

  // ---- search --------------------------------------------------------

  const searchQuery = { limit: SETS, members: MEMBERS, path: true };

  const similarLabel = (name) => `Find ${state.mode === 'moments' ? 'moments' : 'clips'} similar to ${name}`;

  function setMode(mode) {
    state.mode = mode;
    for (const r of document.querySelectorAll('input[name="search-mode"]')) r.checked = r.value === mode;
    for (const b of document.querySelectorAll('#library-list .similar')) b.setAttribute('aria-label', similarLabel(b.dataset.name));
  }
  for (const r of document.querySelectorAll('input[name="search-mode"]')) {
    r.addEventListener('change', () => {
      if (r.checked) setMode(r.value);
    });
  }

  async function searchFile(file) {
    if (!state.collection) {
      notice('Pick a collection to search in.', 'error');
      return;
    }
    if (state.mode === 'moments') {
      await searchMomentsFile(file);
      return;
    }
    $('search-summary').textContent = `Searching with ${file.name}…`;
    const form = new FormData();
    form.append('file', file, file.name);
    const posed = Api.call('positions', { query: { fps: PLAY_FPS }, body: form });
    const answer = Api.call('search', {
      params: { collection: state.collection },
      query: searchQuery,
      body: file,
      headers: { 'Content-Type': 'application/octet-stream' },
    });
    await showAnswer(file.name, posed, answer);
  }

  async function searchSimilar(clip) {
    if (state.mode === 'moments') {
      await searchMomentsOf({ id: clip.id, name: clip.name }, null);
      return;
    }
    $('search-summary').textContent = `Searching for clips like ${clip.name}…`;
    const answer = Api.call('similar', { params: { collection: state.collection, id: clip.id }, query: searchQuery });
    await showAnswer(clip.name, positionsOf(clip.id, PLAY_FPS), answer);
  }

  /**
   * The query's positions and the search answer once both arrive; null when
   * either failed (shown as the search's failure) or another collection was
   * picked meanwhile (then neither is shown).
   */
  async function bothArrived(posed, pending) {
    const collection = state.collection;
    let both;
    try {
      both = await Promise.all([posed, pending]);
    } catch (err) {
      if (collection === state.collection) searchFailed(err);
      return null;
    }
    return collection === state.collection ? both : null;
  }

  async function showAnswer(name, posed, pending) {
    const both = await bothArrived(posed, pending);
    if (!both) return;
    const [q, a] = both;
    $('moments').replaceChildren();
    $('moments').hidden = true;
    $('results').hidden = false;
    state.answer = a;
    state.query = { name, sourceFrameTime: q.source_frame_time };
    queryPlayer.load(q, shortName(name));
    $('query-name').textContent = shortName(name);
    $('query-name').title = name;
    plot.setPath(a.query.path || null);
    const sets = a.sets;
    $('search-summary').dataset.kind = 'info';
    $('search-summary').textContent = sets.length
      ? `${sets.length} motion sets for ${shortName(name)} (${a.query.frames} frames), generation ${a.generation}. ` +
        'Score: the set model’s log-likelihood per frame of the query (higher is closer); d: motion-string distance of a member (0 is equal).'
      : 'No motion set matched.';
    $('results').replaceChildren(...sets.map(setRow));
    const first = sets[0] && sets[0].members[0];
    if (first) playStored(first.id);
  }

  function searchFailed(err) {
    const why = err.code === 'index_not_ready' ? `${describe(err)}. Upload at least two clips and wait for the index.` : describe(err);
    $('search-summary').textContent = `Search failed: ${why}`;
    $('search-summary').dataset.kind = 'error';
    $('results').replaceChildren();
    $('moments').replaceChildren();
  }

  // ---- moments: ranges of stored clips ---------------------------------

  async function searchMomentsFile(file) {
    $('search-summary').textContent = `Searching for moments like ${file.name}…`;
    const form = new FormData();
    form.append('file', file, file.name);
    const posed = Api.call('positions', { query: { fps: PLAY_FPS }, body: form });
    const answer = Api.call('searchSegments', {
      params: { collection: state.collection },
      query: { limit: MOMENTS },
      body: file,
      headers: { 'Content-Type': 'application/octet-stream' },
    });
    await showMoments({ name: file.name }, posed, answer);
  }

  /** Moments like a range of a stored clip (the whole clip when range is null). */
  async function searchMomentsOf(clip, range) {
    setMode('moments');
    const what = range ? `${shortName(clip.name)} frames ${range.start}–${range.end}` : shortName(clip.name);
    $('search-summary').textContent = `Searching for moments like ${what}…`;
    const answer = Api.call('similarSegments', {
      params: { collection: state.collection, id: clip.id },
      query: { start: range ? range.start : undefined, end: range ? range.end : undefined, limit: MOMENTS },
    });
    await showMoments({ name: clip.name, id: clip.id, range }, positionsOf(clip.id, PLAY_FPS), answer);
  }

  /**
   * query: {name, id?, range?}: an uploaded file, or a stored clip's range
   * (then its first hit is that range itself, and the player keeps playing).
   */
  async function showMoments(query, posed, pending) {
    const both = await bothArrived(posed, pending);
    if (!both) return;
    const [q, a] = both;
    state.answer = null;
    state.query = { name: query.name, sourceFrameTime: q.source_frame_time };
    plot.setPath(null);
    queryPlayer.load(q, shortName(query.name));
    if (query.range) queryPlayer.setRange(query.range);
    const r = query.range;
    const label = shortName(query.name) + (r ? ` ${fmt(r.start * q.source_frame_time)}–${fmt(r.end * q.source_frame_time)} s` : '');
    $('query-name').textContent = label;
    $('query-name').title = query.name;
    const hits = a.segments;
    $('search-summary').dataset.kind = 'info';
    $('search-summary').textContent = hits.length
      ? `${hits.length} moments like ${label} (${a.query.frames} frames), generation ${a.generation}. ` +
        `d: mean subsequence-DTW cost of the query against the range (lower is closer); score: the range’s log-likelihood per frame under motion set ${a.query.set}’s model. Click a moment to play only its range.`
      : 'No moment matched.';
    $('results').replaceChildren();
    $('results').hidden = true;
    const list = $('moments');
    list.dataset.queryId = query.id || '';
    // The query's own range, marked among the hits.
    const own = query.id ? { id: query.id, ...(r || { start: 0, end: q.source_frames }) } : null;
    list.replaceChildren(...hits.map((h, i) => momentRow(h, i + 1, own)));
    list.hidden = false;
    // A range search keeps playing the range it came from.
    if (!query.id && hits[0]) playStored(hits[0].id, { start: hits[0].start, end: hits[0].end });
  }

  /** Whether two ranges overlap by at least half of their union. */
  const sameRange = (a, b) => {
    const common = Math.min(a.end, b.end) - Math.max(a.start, b.start);
    return common > 0 && 2 * common >= Math.max(a.end, b.end) - Math.min(a.start, b.start);
  };

  function momentRow(h, rank, query) {
    const range = { start: h.start, end: h.end };
    const own = query && query.id === h.id && sameRange(range, query);
    const host = el('div', { class: 'preview-view' });
    const button = el(
      'button',
      {
        type: 'button',
        class: 'moment',
        dataset: { id: h.id, start: String(h.start), end: String(h.end), own: own ? 'true' : 'false' },
        title: h.name,
        'aria-label': `Play ${h.name} from ${fmt(h.start_s)} to ${fmt(h.end_s)} s (distance ${sig(h.distance)})`,
        onclick: () => playStored(h.id, range),
      },
      host,
      el('span', { class: 'preview-name' }, wrappable(h.name)),
      el('span', { class: 'moment-range' }, `${fmt(h.start_s)}–${fmt(h.end_s)} s`),
      el(
        'span',
        { class: 'moment-figures' },
        el('span', { class: 'moment-distance', title: 'mean subsequence-DTW cost (lower is closer)' }, `d ${sig(h.distance)}`),
        el('span', { class: 'moment-score', title: 'log-likelihood per frame under the query set’s HMM' }, `score ${fmt(h.score, 1)}`),
      ),
      own ? el('span', { class: 'moment-own' }, 'the query range') : null,
    );
    const li = el('li', { class: 'moment-row' }, el('span', { class: 'moment-rank' }, `#${rank}`), button);
    queueMicrotask(() => {
      const player = new Player(host, { compact: true });
      positionsOf(h.id, PREVIEW_FPS)
        .then((d) => {
          player.load(d, d.name);
          player.setRange(range);
        })
        .catch((err) => notice(`Cannot load a preview: ${describe(err)}`, 'error'));
    });
    return li;
  }

  function setRow(s) {
    const previews = s.members.map((m) => {
      const host = el('div', { class: 'preview-view' });
      const button = el(
        'button',
        {
          type: 'button',
          class: 'preview',
          dataset: { id: m.id },
          title: m.name,
          'aria-label': `Play ${m.name} beside the query (distance ${fmt(m.distance)})`,
          onclick: () => playStored(m.id),
        },
        host,
        el('span', { class: 'preview-name' }, wrappable(m.name)),
        el('span', { class: 'preview-distance' }, `d ${fmt(m.distance)}`),
      );
      return { button, host, id: m.id };
    });
    const li = el(
      'li',
      { class: 'set-row', dataset: { set: String(s.set) } },
      el(
        'div',
        { class: 'set-head' },
        el('span', { class: 'set-rank' }, `#${s.rank}`),
        el('span', { class: 'set-score', title: 'log-likelihood per frame of the query under the set’s HMM' }, `score ${fmt(s.score, 1)}`),
        el('span', { class: 'muted' }, `set ${s.set} · ${s.size} clip${s.size === 1 ? '' : 's'}`),
      ),
      el('ul', { class: 'previews' }, ...previews.map((p) => el('li', {}, p.button))),
    );
    // Players start once their elements are on the page.
    queueMicrotask(() => {
      for (const p of previews) {
        const player = new Player(p.host, { compact: true });
        positionsOf(p.id, PREVIEW_FPS)
          .then((d) => player.load(d, d.name))
          .catch((err) => notice(`Cannot load a preview: ${describe(err)}`, 'error'));
      }
    });
    return li;
  }

  dropZone($('search-drop'), (files) => searchFile(files[0]));
  $('search-input').addEventListener('change', (e) => {
    const f = e.target.files[0];
    e.target.value = '';
    if (f) searchFile(f);
  });

  // ---- pose space ----------------------------------------------------

  async function loadPoseSpace() {
    const collection = state.collection;
    let e;
    try {
      e = await Api.call('embedding', { params: { collection }, query: { sample: SAMPLE } });
    } catch (err) {
      if (err.status !== 409) notice(`Cannot read the pose space: ${describe(err)}`, 'error');
      return;
    }
    if (collection !== state.collection) return;
    const options = () => Array.from({ length: e.dims }, (_, i) => el('option', { value: String(i) }, `dim ${i + 1}`));
    const [sx, sy] = [$('axis-x'), $('axis-y')];
    const keep = [Number(sx.value) || 0, sy.value === '' ? 1 : Number(sy.value)];
    sx.replaceChildren(...options());
    sy.replaceChildren(...options());
    sx.disabled = false;
    sy.disabled = false;
    sx.value = String(Math.min(keep[0], e.dims - 1));
    sy.value = String(Math.min(keep[1], e.dims - 1));
    plot.setAxes(Number(sx.value), Number(sy.value));
    plot.setPoints(e.points);
    // A path from an older generation lies in another embedding.
    if (state.answer && state.answer.generation !== e.generation) {
      plot.setPath(null);
      $('search-summary').textContent += ` The index has been rebuilt since (generation ${e.generation}): search again to see the query in the new pose space.`;
    }
    const clusters = new Set(e.points.map((p) => p.cluster)).size;
    $('plot-legend').textContent = `${e.points.length} frames · ${clusters} pose clusters`;
  }

  for (const id of ['axis-x', 'axis-y']) {
    $(id).addEventListener('change', () => plot.setAxes(Number($('axis-x').value), Number($('axis-y').value)));
  }

  loadCollections().catch((err) => notice(`Cannot reach the server: ${describe(err)}`, 'error'));
})();
