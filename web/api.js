'use strict';
// Every request the page makes, named by the API's own routes: the page is
// a client of openapi.yaml like any other. tests/api/web.rs holds each
// (method, path) of ROUTES to the server's route table.

const Api = (() => {
  const ROUTES = {
    listCollections: ['GET', '/collections'],
    getCollection: ['GET', '/collections/{collection}'],
    putCollection: ['PUT', '/collections/{collection}'],
    listClips: ['GET', '/collections/{collection}/clips'],
    getClip: ['GET', '/collections/{collection}/clips/{id}'],
    uploadClip: ['POST', '/collections/{collection}/clips'],
    clipPositions: ['GET', '/collections/{collection}/clips/{id}/positions'],
    similar: ['GET', '/collections/{collection}/clips/{id}/similar'],
    search: ['POST', '/collections/{collection}/search'],
    searchSegments: ['POST', '/collections/{collection}/search/segments'],
    similarSegments: ['GET', '/collections/{collection}/clips/{id}/segments/similar'],
    indexStatus: ['GET', '/collections/{collection}/index'],
    rebuild: ['POST', '/collections/{collection}/index/rebuild'],
    embedding: ['GET', '/collections/{collection}/index/embedding'],
    positions: ['POST', '/positions'],
  };

  /** A non-2xx answer, carrying the API's error object. */
  class ApiError extends Error {
    constructor(status, body, text) {
      const e = (body && body.error) || {};
      super(e.message || text || `HTTP ${status}`);
      this.status = status;
      this.code = e.code || 'http_error';
      this.line = e.line;
      this.column = e.column;
      this.field = e.field;
      this.file = e.file;
      this.joint = e.joint;
    }
  }

  // Paths are relative to the page (no leading slash), so the page also
  // works behind a proxy that serves it under a prefix.
  function url(op, params = {}, query = {}) {
    const route = ROUTES[op];
    if (!route) throw new Error(`unknown API operation ${op}`);
    const path = route[1].replace(/\{(\w+)\}/g, (_, k) => encodeURIComponent(params[k]));
    const pairs = Object.entries(query).filter(([, v]) => v !== undefined && v !== null && v !== '');
    const qs = new URLSearchParams(pairs).toString();
    return path.slice(1) + (qs ? `?${qs}` : '');
  }

  function parse(text) {
    try {
      return text ? JSON.parse(text) : null;
    } catch {
      return null;
    }
  }

  // A server started with API keys wants `Authorization: Bearer <key>`;
  // the page keeps the key the user gave in this browser's local storage.
  const KEY = 'motiondb.apiKey';
  function apiKey() {
    try {
      return localStorage.getItem(KEY) || '';
    } catch {
      return '';
    }
  }
  function setApiKey(key) {
    try {
      if (key) localStorage.setItem(KEY, key);
      else localStorage.removeItem(KEY);
    } catch {
      // Storage may be off (private windows): the key then lasts for no request.
    }
  }
  function withKey(headers = {}) {
    const key = apiKey();
    return key ? { ...headers, Authorization: `Bearer ${key}` } : headers;
  }

  async function call(op, { params, query, body, headers } = {}) {
    const res = await fetch(url(op, params, query), { method: ROUTES[op][0], body, headers: withKey(headers) });
    const text = await res.text();
    const json = parse(text);
    if (!res.ok) throw new ApiError(res.status, json, text);
    return json;
  }

  /**
   * Sends one file as the raw body with XMLHttpRequest, the one browser API
   * that reports upload progress: `onProgress(sent, total)`. Resolves to
   * `{status, body}`; rejects with an ApiError.
   */
  function send(op, { params, query, file, onProgress }) {
    return new Promise((resolve, reject) => {
      const xhr = new XMLHttpRequest();
      xhr.open(ROUTES[op][0], url(op, params, query));
      xhr.setRequestHeader('Content-Type', 'application/octet-stream');
      const key = apiKey();
      if (key) xhr.setRequestHeader('Authorization', `Bearer ${key}`);
      xhr.upload.onprogress = (e) => {
        if (onProgress) onProgress(e.loaded, e.lengthComputable ? e.total : file.size);
      };
      xhr.onload = () => {
        const json = parse(xhr.responseText);
        if (xhr.status >= 200 && xhr.status < 300) resolve({ status: xhr.status, body: json });
        else reject(new ApiError(xhr.status, json, xhr.responseText));
      };
      xhr.onerror = () => reject(new ApiError(0, null, 'the server could not be reached'));
      xhr.send(file);
    });
  }

  return { ROUTES, ApiError, url, call, send, apiKey, setApiKey };
})();
